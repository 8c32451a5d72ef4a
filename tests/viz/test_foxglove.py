"""Foxglove: run.mcap read back with the mcap reader; `view` and `--live` serve the
Foxglove WebSocket protocol to a real client and free their port when they stop."""

import json
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from websockets.sync.client import connect

from safetrack.cli import main
from safetrack.safety.connectivity import adjacency
from safetrack.team.zenoh_transport import free_port

SUBPROTOCOL = "foxglove.sdk.v1"


def read_mcap(path):
    """(topic, log_time, message): protobuf decoded by mcap's protobuf support, JSON parsed."""
    factory = DecoderFactory()
    with open(path, "rb") as handle:
        out = []
        for schema, channel, message in make_reader(handle).iter_messages(log_time_order=True):
            if channel.message_encoding == "json":
                decoded = json.loads(message.data)
            else:
                decoded = factory.decoder_for(channel.message_encoding, schema)(message.data)
            out.append((channel.topic, message.log_time, decoded))
        return out


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    assert (
        main(
            [
                "run",
                "paper-n4m5",
                "--steps",
                "6",
                "--mcap",
                "--out",
                str(out),
                "--quiet",
                "--no-animation",
            ]
        )
        == 0
    )
    return out


def test_every_channel_has_a_message_per_step_on_the_scenarios_clock(recorded):
    messages = read_mcap(recorded / "run.mcap")
    for topic in ("/scene", "/metrics"):
        times = [t for name, t, _ in messages if name == topic]
        assert times == [int(step * 1.0 * 1e9) for step in range(7)]  # T + 1, t * dt
    rows = [m for name, _, m in messages if name == "/metrics"]
    assert [row["step"] for row in rows] == list(range(7))


def test_a_scene_holds_the_robots_targets_and_edges_of_trajectory_npz(recorded):
    data = np.load(recorded / "trajectory.npz")
    scenes = [m for name, _, m in read_mcap(recorded / "run.mcap") if name == "/scene"]
    t = 4
    entities = {e.id: e for e in scenes[t].entities}
    position = lambda p: [p.pose.position.x, p.pose.position.y]  # noqa: E731
    true = [position(s) for s in entities["robots_true"].spheres]
    np.testing.assert_allclose(true, data["true_robots"][t], atol=1e-9)
    est = [position(s) for s in entities["robots_estimated"].spheres]
    np.testing.assert_allclose(est, data["est_robots"][t], atol=1e-9)
    targets = [position(c) for c in entities["targets_true"].cubes]
    np.testing.assert_allclose(targets, data["true_targets"][t], atol=1e-9)
    assert len(entities["robots_estimated"].lines) == 4  # an ellipse per robot
    A = adjacency(data["true_robots"][t], 8.0)
    edges = [(l.points[0], l.points[1]) for l in entities["edges"].lines]
    assert len(edges) == int((A[np.triu_indices(4, 1)] > 0).sum())
    planned = [position(s) for s in entities["planned"].spheres]
    np.testing.assert_allclose(planned, data["est_robots"][t - 1] + data["u"][t - 1], atol=1e-9)


def advertised(url_port, expected, timeout=20.0):
    """Connect with the Foxglove subprotocol; the topics of the advertise messages."""
    topics = set()
    deadline = time.monotonic() + timeout
    while True:  # the server may not be up yet
        try:
            ws = connect(f"ws://127.0.0.1:{url_port}", subprotocols=[SUBPROTOCOL])
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.01)
    with ws:
        assert ws.subprotocol == SUBPROTOCOL
        while not expected <= topics:
            message = ws.recv(timeout=timeout)
            if isinstance(message, str):
                data = json.loads(message)
                if data.get("op") == "advertise":
                    topics |= {c["topic"] for c in data["channels"]}
    return topics


def port_is_free(port):
    with socket.socket() as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        probe.bind(("127.0.0.1", port))
        probe.listen()
    return True


def test_view_replays_to_a_foxglove_client_and_stops_on_ctrl_c(recorded):
    port = free_port()
    view = subprocess.Popen(
        [sys.executable, "-m", "safetrack.cli", "view", str(recorded), "--port", str(port)],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = view.stderr.readline()
        assert "replaying" in line and "app.foxglove.dev" in line
        assert advertised(port, {"/scene", "/metrics"}) >= {"/scene", "/metrics"}
        view.send_signal(signal.SIGINT)
        assert view.wait(timeout=10) == 0
        assert port_is_free(port)
    finally:
        if view.poll() is None:
            view.kill()


def test_live_streams_a_run_while_it_runs(tmp_path, capsys):
    port = free_port()
    seen = {}

    def client():
        seen["topics"] = advertised(port, {"/scene", "/metrics"})

    thread = threading.Thread(target=client)
    thread.start()
    args = ["run", "paper-n4m5", "--steps", "50", "--live", "--port", str(port)]
    assert main([*args, "--out", str(tmp_path), "--quiet", "--no-animation"]) == 0
    thread.join(timeout=30)
    assert seen["topics"] >= {"/scene", "/metrics"}
    assert "live view:" in capsys.readouterr().err
    assert port_is_free(port)


def test_view_without_a_recording_is_a_one_line_error(tmp_path, capsys):
    assert main(["view", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no run.mcap here" in err[0]


def test_team_mode_records_its_network_too(tmp_path):
    args = ["team", "paper-n4m5", "--steps", "3", "--mcap", "--out", str(tmp_path)]
    assert main([*args, "--quiet", "--no-animation"]) == 0
    messages = read_mcap(tmp_path / "run.mcap")
    network = [m for name, _, m in messages if name == "/network"]
    assert [row["step"] for row in network] == [0, 1, 2, 3]
    assert all(row["live_robots"] == 4 for row in network)
