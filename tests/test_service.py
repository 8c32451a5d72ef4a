"""`safetrack serve`: a real service process on a loopback port, a real Zenoh client:
the answers `safetrack plan` gives, an error reply for a bad request (and the service
goes on), a clean stop on SIGTERM that frees the port."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from safetrack.cli import main
from safetrack.service import request
from safetrack.team.zenoh_transport import free_port, session_config

ROOT = Path(__file__).parents[1]
PROBLEM = ROOT / "examples" / "plan-n10m10.json"


@pytest.fixture
def service():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "safetrack.cli",
            "serve",
            "--listen",
            endpoint,
            "--key",
            "test/plan",
        ],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert "serving plans on test/plan" in process.stderr.readline()
        session = zenoh.open(session_config(connect=[endpoint]))
        yield process, session, endpoint
        session.close()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


def ask(session, problem):
    for _ in range(50):  # the first query may go out before the link is up
        try:
            return request(session, problem, key="test/plan", timeout=2.0)
        except TimeoutError:
            time.sleep(0.1)
    raise TimeoutError


def test_serve_answers_as_plan_does_reports_errors_and_stops_cleanly(service, capsys):
    process, session, endpoint = service
    problem = json.loads(PROBLEM.read_text())
    ok, reply, _ = ask(session, problem)
    assert main(["plan", str(PROBLEM)]) == 0
    planned = json.loads(capsys.readouterr().out)
    assert ok and reply["controls"] == planned["controls"]
    # serve runs the compiled kernels, a one-off plan the numpy ones: f agrees to 1e-12.
    assert reply["objective"] == pytest.approx(planned["objective"], rel=1e-12)
    assert reply["planner"] == "greedy"
    ok, reply, _ = ask(session, b"{not json")
    assert not ok and reply["error"].startswith("problem: not valid JSON")
    invalid = {**problem, "robots": {"mean": problem["robots"]["mean"], "cov": [[1.0]]}}
    ok, reply, _ = ask(session, invalid)
    assert not ok and reply["error"] == "problem: robots.cov: must have shape (20, 20), got (1, 1)"
    ok, reply, _ = ask(session, problem)  # and it keeps serving
    assert ok and reply["controls"] == planned["controls"]
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=10) == 0
    assert "stopped after 4 request(s)" in process.stderr.read()
    host, port = endpoint.removeprefix("tcp/").rsplit(":", 1)
    import socket

    with socket.socket() as probe:  # the port is free again
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        probe.bind((host, int(port)))
        probe.listen()


def test_serve_stops_on_ctrl_c(service):
    process, session, _ = service
    assert ask(session, json.loads(PROBLEM.read_text()))[0]
    process.send_signal(signal.SIGINT)
    assert process.wait(timeout=10) == 0


def test_serve_refuses_an_endpoint_it_cannot_listen_on(capsys):
    assert main(["serve", "--listen", "tcp/256.0.0.1:1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("safetrack: error: --listen: cannot listen")
