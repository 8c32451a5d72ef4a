"""`safetrack team`: exactness against `run`, faults, bad scenarios (memory transport)."""

import csv
import json

import numpy as np
import pytest
import yaml

from safetrack.cli import main
from safetrack.config import builtin_scenarios
from safetrack.sim.metrics import TIMING_COLUMNS

NON_NUMERIC = ("qp_status", "qp_mode", "qp_active")


def read(path):
    return list(csv.DictReader(path.open()))


def assert_same_metrics(a, b, rtol=1e-9):
    assert len(a) == len(b) and list(a[0]) == list(b[0])
    for row_a, row_b in zip(a, b, strict=True):
        for key in row_a:
            if key in TIMING_COLUMNS:
                continue
            if key in NON_NUMERIC:
                assert row_a[key] == row_b[key], (row_a["step"], key)
            else:
                np.testing.assert_allclose(
                    float(row_a[key]),
                    float(row_b[key]),
                    rtol=rtol,
                    atol=1e-12,
                    err_msg=f"step {row_a['step']} {key}",
                )


@pytest.mark.parametrize("name", ["paper-n5m5", "gps-denied-n5m5"])
def test_team_reproduces_run_exactly(tmp_path, name):
    """Memory transport, no loss, flood, greedy: every robot's belief is the centralized
    one, from the measurement before the first move on, and with every robot's own GPS
    gate deciding as the centralized filter's does."""
    for command in ("run", "team"):
        out = str(tmp_path / command)
        assert main([command, name, "--out", out, "--no-animation", "--quiet"]) == 0
    assert_same_metrics(
        read(tmp_path / "run" / "metrics.csv"), read(tmp_path / "team" / "metrics.csv")
    )
    network = read(tmp_path / "team" / "network.csv")
    assert len(network) == 51
    assert all(
        float(r["belief_spread_robots"]) == 0 == float(r["belief_spread_targets"]) for r in network
    )
    assert all(int(r["messages_dropped"]) == 0 and int(r["live_robots"]) == 5 for r in network)
    run = np.load(tmp_path / "run" / "trajectory.npz")
    team = np.load(tmp_path / "team" / "trajectory.npz")
    np.testing.assert_allclose(team["true_robots"], run["true_robots"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(team["u"], run["u"], rtol=0, atol=1e-12)
    assert team["beliefs_robots"].shape == (51, 5, 5, 2) and team["alive"].all()
    np.testing.assert_array_equal(team["gps_used"], run["gps_used"])
    np.testing.assert_allclose(team["posterior0_robots"], run["posterior0_robots"], atol=1e-12)


def with_blocks(tmp_path, name="s.yaml", **blocks):
    data = yaml.safe_load(builtin_scenarios()["paper-n4m5"])
    data.update(blocks)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def test_sequential_planning_equals_replicated(tmp_path):
    outs = []
    for planning in ("replicated", "sequential"):
        path = with_blocks(tmp_path, f"{planning}.yaml", steps=15, team={"planning": planning})
        outs.append(tmp_path / planning)
        assert main(["team", str(path), "--out", str(outs[-1]), "--no-animation", "--quiet"]) == 0
    assert_same_metrics(read(outs[0] / "metrics.csv"), read(outs[1] / "metrics.csv"))
    sequential = read(outs[1] / "network.csv")[1:]
    # Choices are flooded: robot i decides after 0..i-1, so planning takes sub-rounds too.
    replicated = read(outs[0] / "network.csv")[1:]
    assert all(
        int(s["sub_rounds"]) > int(r["sub_rounds"])
        for s, r in zip(sequential, replicated, strict=True)
    )


def test_relay_scenario_survives_a_death_and_loss(tmp_path):
    out = tmp_path / "relay"
    assert main(["team", "team-n6m5-relay", "--out", str(out), "--quiet"]) == 0
    metrics, network = read(out / "metrics.csv"), read(out / "network.csv")
    assert [int(r["live_robots"]) for r in network] == [6] * 25 + [5] * 26
    assert sum(int(r["messages_dropped"]) for r in network) > 0
    # Survivors keep tracking: the targets' error after the death stays at its level before.
    before = np.mean([float(r["sq_err_targets"]) for r in metrics[15:25]])
    after = np.mean([float(r["sq_err_targets"]) for r in metrics[30:]])
    assert after < 5 * before and after < 2.0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["team"]["faults"] == [
        {"robot": 3, "step": 25, "kind": "killed", "noticed_s": 0.0}
    ]
    data = np.load(out / "trajectory.npz")
    assert np.isnan(data["true_robots"][25:, 3]).all() and not data["alive"][25:, 3].any()
    for figure in ("fig2.png", "map.png", "network.png"):
        assert (out / "figures" / figure).stat().st_size > 1000


@pytest.mark.parametrize(
    ("blocks", "args", "message"),
    [
        (
            {"team": {"transport": "carrier-pigeon"}},
            [],
            "team.transport: Input should be 'memory' or 'zenoh'",
        ),
        ({"team": {"estimation": "gossip"}}, [], "team.estimation"),
        ({"team": {"planning": "colourful"}}, [], "team.planning"),
        ({"team": {"consensus_rounds": 0}}, [], "team.consensus_rounds"),
        (
            {"team": {"planning": "parallel"}, "planner": {"kind": "random"}},
            [],
            "team.planning: parallel is the distributed greedy",
        ),
        (
            {"team": {"estimation": "consensus"}, "model": {"estimator": "joint"}},
            [],
            "team.estimation: consensus averages the decoupled belief",
        ),
        (
            {"team": {"estimation": "consensus", "horizon": 5.0}},
            [],
            "team.horizon: 5 m must be at least team.safety_radius + safety.comm_range",
        ),
        (
            {"model": {"estimator": "joint", "observer_uncertainty": True}},
            [],
            "model.observer_uncertainty: a term of the decoupled target update",
        ),
        (
            {"model": {"observer_correlation": "bounded"}},
            [],
            "model.observer_correlation: a form of the observer term; it needs",
        ),
        (
            {"team": {"consensus_target_pass": True}},
            [],
            "team.consensus_target_pass: a pass of consensus; needs team.estimation consensus",
        ),
        (
            {"team": {"estimation": "consensus", "consensus_novel": "packed", "horizon": 40.0}},
            [],
            "team.consensus_novel: packed subtracts a robot's own readings",
        ),
        ({"team": {"consensus_novel": "pooled"}}, [], "team.consensus_novel: Input should be"),
        ({"team": {"consensus_lag": -1}}, [], "team.consensus_lag: Input should be greater"),
        ({"team": {"consensus_lag": 1}}, [], "team.consensus_lag: packs past steps' novel"),
        (
            {"team": {"estimation": "consensus", "consensus_lag": 1, "horizon": 40.0}},
            [],
            "team.consensus_lag: packs past steps' novel",
        ),
        (
            {
                "team": {
                    "estimation": "consensus",
                    "consensus_lag": 1,
                    "consensus_target_pass": True,
                }
            },
            [],
            "team.consensus_lag: filters past steps' robot blocks again",
        ),
        ({"network": {"loss": 1.0}}, [], "network.loss"),
        ({}, ["--loss", "-0.1"], "--loss: Input should be greater than or equal to 0 (got -0.1)"),
        ({"failures": [{"robot": 4, "step": 3}]}, [], "failures.0.robot: no robot 4"),
        ({"failures": [{"robot": 1, "step": 99}]}, [], "failures.0.step: 99 is beyond steps"),
        (
            {"failures": [{"robot": 1, "step": 2}, {"robot": 1, "step": 3}]},
            [],
            "failures.1.robot: robot 1 is already listed as failing",
        ),
        ({"failures": [{"robot": 1}]}, [], "failures.0.step: missing required key"),
        (
            {"team": {"planning": "sequential"}, "planner": {"kind": "random"}},
            [],
            "team.planning: sequential",
        ),
    ],
)
def test_bad_team_scenarios_are_refused(tmp_path, capsys, blocks, args, message):
    path = with_blocks(tmp_path, **blocks)
    out = tmp_path / "out"
    assert main(["team", str(path), "--out", str(out), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not out.exists()
