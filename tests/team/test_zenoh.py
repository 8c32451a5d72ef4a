"""Team mode over real Zenoh sessions, one spawned process per robot: the memory
transport's numbers, kills noticed through liveliness, and every child and port cleaned up
(also on Ctrl-C)."""

import csv
import multiprocessing
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from safetrack.config import Scenario, load_scenario
from safetrack.sim.metrics import TIMING_COLUMNS
from safetrack.team.launch import run_team
from safetrack.team.zenoh_transport import ZenohTransport

pytestmark = pytest.mark.slow  # real robot processes over Zenoh

# The step timeout of runs compared with the memory transport: a robot late under a loaded
# machine would miss its answer and the numbers would differ for no fault of the
# transport. A run that keeps time waits for no timeout, so a long one costs nothing.
EQUAL_TIMEOUT = 60.0


def port_is_free(endpoint):
    host, port = endpoint.removeprefix("tcp/").rsplit(":", 1)
    with socket.socket() as probe:
        # Closed connections linger in TIME_WAIT; only a listener makes bind + listen fail.
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        probe.bind((host, int(port)))
        probe.listen()
    return True


def numeric(rows):
    return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in rows]


def how_it_ran(run, transport) -> str:
    """What a failed comparison needs to tell a transport's fault from the node's: the
    steps with a timeout or a dropped record, the faults, how the run ended."""
    keys = ("timeouts", "records_rejected", "replies_rejected", "inputs_clipped")
    troubled = [
        {"step": row["step"], **{k: row[k] for k in keys if row.get(k)}}
        for row in run.network
        if any(row.get(k) for k in keys)
    ]
    return (
        f"steps with trouble {troubled}; faults {run.team.get('faults')}; "
        f"ended {run.team.get('ended')}; world rejected {dict(transport.rejected)}; "
        f"unacknowledged deaths {transport.unacknowledged}"
    )


def test_zenoh_gives_the_memory_numbers_with_loss_and_a_kill():
    data = load_scenario("paper-n5m5", steps=10, loss=0.1).model_dump(mode="json")
    scenario = Scenario.model_validate({**data, "failures": [{"robot": 2, "step": 5}]})
    memory = run_team(scenario)
    transport = ZenohTransport(step_timeout=EQUAL_TIMEOUT)
    zenoh_run = run_team(scenario, transport=transport)
    assert numeric(zenoh_run.metrics) == numeric(memory.metrics), how_it_ran(zenoh_run, transport)
    np.testing.assert_array_equal(zenoh_run.true_robots, memory.true_robots)
    (fault,) = zenoh_run.team["faults"]
    assert fault["robot"] == 2 and fault["step"] == 5 and fault["noticed_s"] < 1.5
    assert [row["live_robots"] for row in zenoh_run.network] == [5] * 5 + [4] * 6
    assert sum(row["messages_dropped"] for row in zenoh_run.network) > 0
    assert all(row["timeouts"] == 0 for row in zenoh_run.network)
    # Every robot process has exited and the world's port is free again.
    assert not transport.processes and port_is_free(transport.endpoint)
    assert not [p for p in multiprocessing.active_children() if p.name.startswith("safetrack")]


def test_a_robot_killed_from_outside_is_noticed_and_the_run_goes_on():
    scenario = load_scenario("paper-n4m5", steps=6)
    transport = ZenohTransport(step_timeout=2.0)

    def kill_robot_1(t):
        if t == 2:
            os.kill(transport.processes[1].pid, signal.SIGKILL)

    result = run_team(scenario, progress=kill_robot_1, transport=transport)
    assert result.team["faults"][0]["robot"] == 1 and result.team["faults"][0]["kind"] == "died"
    assert [row["live_robots"] for row in result.network][-1] == 3
    assert all(row["lambda2_true"] > 0 for row in result.metrics)


def test_ctrl_c_stops_world_and_robots(tmp_path):
    out = tmp_path / "out"
    command = [sys.executable, "-m", "safetrack.cli", "team", "paper-n5m5", "--transport", "zenoh"]
    process = subprocess.Popen(
        [*command, "--steps", "500", "--out", str(out), "--quiet"],
        start_new_session=True,
        stderr=subprocess.PIPE,
        text=True,
    )
    group = os.getpgid(process.pid)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:  # wait until the five robot processes run
        children = subprocess.run(["pgrep", "-g", str(group)], capture_output=True, text=True)
        if len(children.stdout.split()) >= 6:
            break
        time.sleep(0.2)
    time.sleep(3.0)  # well inside the run
    os.killpg(group, signal.SIGINT)  # what a terminal's Ctrl-C does
    assert process.wait(timeout=30) == 130
    assert "interrupted" in process.stderr.read()
    # Nothing of the run's process group outlives it (multiprocessing's resource
    # tracker may take a moment to see its parent gone).
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        left = subprocess.run(["pgrep", "-a", "-g", str(group)], capture_output=True, text=True)
        if not left.stdout.strip():
            break
        time.sleep(0.1)
    assert left.stdout.strip() == ""
    assert not (out / "summary.json").exists()


def test_a_robot_too_slow_for_the_step_timeout_gets_zero_input(tmp_path):
    from safetrack.cli import main

    path = tmp_path / "slow.yaml"
    path.write_text(
        "name: slow\nsteps: 3\nrobots: {initial: {layout: circle, count: 3, radius: 3.0}}\n"
        "targets: {initial: [[1.0, 1.0]]}\nteam: {transport: zenoh, step_timeout: 0.0005}\n"
    )
    out = tmp_path / "out"
    assert main(["team", str(path), "--out", str(out), "--no-animation", "--quiet"]) == 0
    with open(out / "network.csv") as f:
        network = list(csv.DictReader(f))
    assert sum(int(row["timeouts"]) for row in network) >= 3  # timeouts counted
    data = np.load(out / "trajectory.npz")
    statuses = [line.split(",")[14] for line in (out / "metrics.csv").read_text().splitlines()[2:]]
    # Where no robot's Action was in time (qp_status "timeout"), no robot moved.
    late = [t for t, status in enumerate(statuses) if status == "timeout"]
    assert late and all(np.all(data["u"][t] == 0.0) for t in late)


@pytest.mark.parametrize(
    "extra", [{"consensus_target_pass": True}, {"consensus_lag": 2}], ids=["target-pass", "lag"]
)
def test_consensus_and_parallel_give_the_memory_numbers_over_zenoh(extra):
    """Consensus records (binary arrays), Turns and Choices over real sessions: the same
    run as in memory, bit for bit in every non-timing column; the target pass's records
    (no robot block) included, and the past steps' records of ``team.consensus_lag``
    (without prior pairs but the oldest's)."""
    data = load_scenario("paper-n5m5", steps=5).model_dump(mode="json")
    data["model"].update(sensing_range=5.0, observer_uncertainty=True)
    data["team"].update(estimation="consensus", planning="parallel", consensus_rounds=2, **extra)
    scenario = Scenario.model_validate(data)
    memory = run_team(scenario)
    transport = ZenohTransport(step_timeout=EQUAL_TIMEOUT)
    zenoh_run = run_team(scenario, transport=transport)
    assert numeric(zenoh_run.metrics) == numeric(memory.metrics), how_it_ran(zenoh_run, transport)
    # Wall times, and the world <-> robot traffic, differ.
    wall = ("step_wall_ms", "transport_bytes", "compute_ms_median", "compute_ms_max")
    assert [{k: v for k, v in r.items() if k not in wall} for r in zenoh_run.network] == [
        {k: v for k, v in r.items() if k not in wall} for r in memory.network
    ]
    assert max(row["colours"] for row in memory.network) > 1  # the premise: parallel ran
    assert not transport.processes and port_is_free(transport.endpoint)
