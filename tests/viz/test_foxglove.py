"""Foxglove: run.mcap read back with the mcap reader; `view` and `--live` serve the
Foxglove WebSocket protocol to a real client, under both of its subprotocol names, and
free their port when they stop."""

import csv
import json
import math
import signal
import socket
import struct
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from websockets.exceptions import ConnectionClosedError, InvalidMessage
from websockets.sync.client import connect

from safetrack.cli import main
from safetrack.config import builtin_scenarios
from safetrack.safety.connectivity import adjacency
from safetrack.team.zenoh_transport import free_port

# A connection the bridge closes before any HTTP reply: the client sees the close while
# reading the reply, or, if it comes first, while still sending its request.
REFUSED = (InvalidMessage, ConnectionClosedError)
SUBPROTOCOL = "foxglove.sdk.v1"
LEGACY = "foxglove.websocket.v1"  # what Lichtblick and older Foxglove apps ask for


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


def connected(port, subprotocol=SUBPROTOCOL, timeout=20.0):
    """A websocket client of 127.0.0.1:``port`` asking for ``subprotocol`` (retried while
    the server is not up yet)."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return connect(f"ws://127.0.0.1:{port}", subprotocols=[subprotocol])
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.01)


def advertised_channels(ws, expected, timeout=20.0):
    """{topic: channel} of the advertise messages, once every topic of ``expected`` came."""
    channels = {}
    while not expected <= channels.keys():
        message = ws.recv(timeout=timeout)
        if isinstance(message, str):
            data = json.loads(message)
            if data.get("op") == "advertise":
                channels |= {c["topic"]: c for c in data["channels"]}
    return channels


def advertised(url_port, expected, timeout=20.0, subprotocol=SUBPROTOCOL):
    """Connect asking for ``subprotocol``; the topics of the advertise messages."""
    with connected(url_port, subprotocol, timeout) as ws:
        assert ws.subprotocol == subprotocol
        return set(advertised_channels(ws, expected, timeout))


def metrics_steps(ws, channels, last, timeout=20.0):
    """Subscribe to every channel of ``channels`` (advertised_channels'); [(step, arrival
    time)] of the /metrics messages until one of step ``last`` or later."""
    ws.send(
        json.dumps(
            {
                "op": "subscribe",
                "subscriptions": [{"id": c["id"], "channelId": c["id"]} for c in channels.values()],
            }
        )
    )
    metrics, steps = channels["/metrics"]["id"], []
    while not steps or steps[-1][0] < last:
        message = ws.recv(timeout=timeout)
        # Message Data: opcode 1, subscription id (u32), log time (u64), the payload.
        if isinstance(message, bytes) and message[0] == 1:
            subscription, _ = struct.unpack_from("<IQ", message, 1)
            if subscription == metrics:
                steps.append((json.loads(message[13:])["step"], time.monotonic()))
    return steps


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
        for subprotocol in (LEGACY, SUBPROTOCOL):  # Lichtblick's name, then the SDK's
            with connected(port, subprotocol) as ws:
                assert ws.subprotocol == subprotocol
                channels = advertised_channels(ws, {"/scene", "/metrics"})
                assert channels["/metrics"]["schemaName"] == "safetrack.Metrics"
                assert metrics_steps(ws, channels, 0)  # the replay's messages come through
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
    _, schemas = recorded_schemas(tmp_path / "run.mcap")
    name, encoding, schema = schemas["/network"]
    assert (name, encoding, schema["title"]) == ("safetrack.Network", "jsonschema", name)
    assert list(schema["properties"]) == csv_header(tmp_path / "network.csv")
    assert {field["type"] for field in schema["properties"].values()} == {"number"}
    assert_rows_follow(schema, network)
    metrics = schemas["/metrics"][2]
    assert list(metrics["properties"]) == csv_header(tmp_path / "metrics.csv")
    assert_rows_follow(metrics, [m for name, _, m in messages if name == "/metrics"])


def csv_header(path):
    with open(path, newline="") as handle:
        return next(csv.reader(handle))


def assert_rows_follow(schema, rows):
    """Every row a JSON object of the schema's fields: strings and numbers as it says."""
    properties = schema["properties"]
    for row in rows:
        assert set(row) <= set(properties), set(row) - set(properties)
        for key, value in row.items():
            if properties[key]["type"] == "string":
                assert isinstance(value, str), (key, value)
            else:
                assert isinstance(value, int | float) and not isinstance(value, bool), (key, value)


def recorded_schemas(path):
    """(header profile, {topic: (schema name, encoding, parsed schema)}) by the mcap reader."""
    with open(path, "rb") as handle:
        reader = make_reader(handle)
        profile = reader.get_header().profile
        summary = reader.get_summary()
        schemas = {}
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            parsed = json.loads(schema.data) if schema.encoding == "jsonschema" else None
            schemas[channel.topic] = (schema.name, schema.encoding, parsed)
    return profile, schemas


def test_the_metrics_channel_has_a_named_schema_of_metrics_csvs_columns(recorded):
    profile, schemas = recorded_schemas(recorded / "run.mcap")
    assert profile == "safetrack"
    assert schemas["/scene"][:2] == ("foxglove.SceneUpdate", "protobuf")
    name, encoding, schema = schemas["/metrics"]
    assert (name, encoding, schema["title"], schema["type"]) == (
        "safetrack.Metrics",
        "jsonschema",
        "safetrack.Metrics",
        "object",
    )
    assert list(schema["properties"]) == csv_header(recorded / "metrics.csv")
    # One type per field: the apps' schema readers take no list such as ["number", "null"].
    types = {key: field["type"] for key, field in schema["properties"].items()}
    assert {k for k, t in types.items() if t == "string"} == {"qp_status", "qp_mode", "qp_active"}
    assert set(types.values()) == {"string", "number"}
    rows = [m for name, _, m in read_mcap(recorded / "run.mcap") if name == "/metrics"]
    assert len(rows) == 7
    assert_rows_follow(schema, rows)


def test_a_value_that_is_not_finite_is_left_out_of_its_message():
    from safetrack.viz.foxglove import _json_row

    row = {"step": 3, "lambda2_est": math.nan, "min_dist_true": math.inf, "qp_mode": "nominal"}
    assert _json_row(row) == {"step": 3, "qp_mode": "nominal"}


def quick_scenario(tmp_path, dt):
    """paper-n4m5 with its step ``dt`` seconds long, as a scenario file."""
    text = builtin_scenarios()["paper-n4m5"]
    assert "\ndt: 1.0\n" in text
    path = tmp_path / "quick.yaml"
    path.write_text(text.replace("\ndt: 1.0\n", f"\ndt: {dt}\n"))
    return path


def test_live_wait_holds_the_run_for_a_lichtblick_client_and_realtime_paces_it(tmp_path, capsys):
    """A client asking for foxglove.websocket.v1 connects to --live --wait well after the
    server is up and receives step 0 and every step after it; with --realtime they come dt
    apart."""
    port, dt, steps = free_port(), 0.5, 6
    seen = {}

    def client():
        deadline = time.monotonic() + 20
        while True:  # the server is up once it takes a connection
            try:
                socket.create_connection(("127.0.0.1", port)).close()
                break
            except OSError:
                assert time.monotonic() < deadline
                time.sleep(0.01)
        time.sleep(1.5)  # a run that did not wait would be past step 0, and over
        with connected(port, LEGACY) as ws:
            seen["subprotocol"] = ws.subprotocol
            channels = advertised_channels(ws, {"/scene", "/metrics"})
            seen["schema"] = json.loads(channels["/metrics"]["schema"])
            seen["steps"] = metrics_steps(ws, channels, steps)

    thread = threading.Thread(target=client)
    thread.start()
    args = ["run", str(quick_scenario(tmp_path, dt)), "--steps", str(steps), "--live", "--wait"]
    args += ["--realtime", "--port", str(port), "--out", str(tmp_path / "out")]
    try:
        assert main([*args, "--quiet", "--no-animation"]) == 0
    finally:
        thread.join(timeout=30)
    assert seen["subprotocol"] == LEGACY
    # The live schema, set before the run, names the columns the run then wrote.
    assert list(seen["schema"]["properties"]) == csv_header(tmp_path / "out" / "metrics.csv")
    received = [step for step, _ in seen["steps"]]
    assert received == list(range(steps + 1))  # step 0 included: the run waited
    # Step t is sent no earlier than t * dt after step 0; it arrives no earlier than that
    # after step 0 did, less step 0's own delay (loopback, two busy cores: bounded loosely).
    arrivals = [t for _, t in seen["steps"]]
    assert all(late - arrivals[0] >= t * dt - 0.25 for t, late in enumerate(arrivals)), arrivals
    assert "waiting for a Foxglove client" in capsys.readouterr().err
    assert port_is_free(port)


def test_ctrl_c_while_waiting_for_a_client_stops_cleanly(tmp_path):
    port, out = free_port(), tmp_path / "out"
    args = ["run", "paper-n4m5", "--steps", "3", "--live", "--wait", "--port", str(port)]
    run = subprocess.Popen(
        [sys.executable, "-m", "safetrack.cli", *args, "--out", str(out), "--no-animation"],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        lines = [run.stderr.readline() for _ in range(2)]
        assert "live view:" in lines[0] and "waiting for a Foxglove client" in lines[1], lines
        run.send_signal(signal.SIGINT)
        assert run.wait(timeout=20) == 130
        rest = run.stderr.read()
        assert "interrupted" in rest and "Traceback" not in rest
        assert not out.exists()  # nothing written
        assert port_is_free(port)
    finally:
        if run.poll() is None:
            run.kill()


def test_realtime_alone_paces_the_run_and_changes_no_result(tmp_path):
    """paper-n4m5's dt is 1 s: 4 paced steps take 4 s however fast they compute, far more
    than the unpaced run's steps; the results stay the same."""
    steps = 4
    common = ["paper-n4m5", "--steps", str(steps), "--quiet", "--no-animation"]
    start = time.monotonic()
    assert main(["run", *common, "--out", str(tmp_path / "plain")]) == 0
    plain_s = time.monotonic() - start
    start = time.monotonic()
    assert main(["run", *common, "--realtime", "--out", str(tmp_path / "paced")]) == 0
    paced_s = time.monotonic() - start
    assert paced_s >= steps * 1.0 and paced_s >= plain_s + steps * 1.0 / 2, (plain_s, paced_s)
    plain, paced = (np.load(tmp_path / name / "trajectory.npz") for name in ("plain", "paced"))
    assert plain.files == paced.files
    for key in plain.files:
        np.testing.assert_array_equal(plain[key], paced[key], err_msg=key)


def test_clients_that_hold_every_slot_without_a_word_are_let_go(monkeypatch):
    """MAX_CLIENTS clients that finish the handshake and then neither read nor write are
    closed after IDLE_TIMEOUT_S, and a new client is served."""
    import foxglove

    from safetrack.viz import ws_bridge
    from safetrack.viz.foxglove import Server

    monkeypatch.setattr(ws_bridge, "IDLE_TIMEOUT_S", 1.0)
    server = Server(0, foxglove.Context())
    port = server.port
    idle = []
    try:
        for _ in range(ws_bridge.MAX_CLIENTS):
            sock = socket.create_connection(("127.0.0.1", port))
            sock.sendall(
                b"GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
                b"Sec-WebSocket-Protocol: " + SUBPROTOCOL.encode() + b"\r\n\r\n"
            )
            idle.append(sock)
        time.sleep(0.3)
        with pytest.raises(REFUSED):  # every slot is held
            connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], open_timeout=5)
        time.sleep(2.0)  # past the idle timeout: the bridge lets them go
        with connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL]) as ws:
            assert json.loads(ws.recv(timeout=5))["op"] == "serverInfo"
    finally:
        for sock in idle:
            sock.close()
        server.stop()
    assert port_is_free(port)


def test_the_bridge_bounds_what_a_connection_can_ask():
    """A header that never ends is dropped, connections beyond MAX_CLIENTS are refused,
    and the server serves on afterwards; stopping frees the port."""
    import foxglove

    from safetrack.viz.foxglove import Server
    from safetrack.viz.ws_bridge import MAX_CLIENTS, MAX_HEADER_BYTES

    server = Server(0, foxglove.Context())
    port = server.port
    idle = []
    try:
        with socket.create_connection(("127.0.0.1", port)) as flood:
            flood.sendall(b"GET / HTTP/1.1\r\nX: " + b"a" * MAX_HEADER_BYTES)
            flood.settimeout(10)
            assert flood.recv(1) == b""  # closed by the bridge
        idle = [socket.create_connection(("127.0.0.1", port)) for _ in range(MAX_CLIENTS)]
        time.sleep(0.2)  # the bridge has taken them in
        with pytest.raises(REFUSED):  # closed before any HTTP reply
            connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], open_timeout=5)
        for sock in idle:
            sock.close()
        deadline = time.monotonic() + 10
        while True:
            try:
                with connect(f"ws://127.0.0.1:{port}", subprotocols=[LEGACY]) as ws:
                    assert json.loads(ws.recv(timeout=5))["op"] == "serverInfo"
                break
            except (OSError, InvalidMessage):  # the refused ones may still be closing
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
    finally:
        for sock in idle:
            sock.close()
        server.stop()
    assert port_is_free(port)
