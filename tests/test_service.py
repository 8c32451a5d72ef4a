"""`safetrack serve`: a real service process on a loopback port, a real Zenoh client:
the answers `safetrack plan` gives, an error reply for a bad request (and the service
goes on), a clean stop on SIGTERM that frees the port; hostile requests answered with
errors while the service stays available, within its deadline and its memory."""

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from hostile import HOSTILE, HUNGRY, SLOW, VALID

from safetrack.cli import main
from safetrack.service import QUEUE, request
from safetrack.team.zenoh_transport import free_port, session_config

pytestmark = pytest.mark.slow  # real service processes over Zenoh

ROOT = Path(__file__).parents[1]
PROBLEM = ROOT / "examples" / "plan-n10m10.json"


@contextlib.contextmanager
def running(*args):
    """A `safetrack serve` process on a free loopback port and a client session on it."""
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
            *args,
        ],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert "serving plans on test/plan" in process.stderr.readline()
        session = zenoh.open(session_config(connect=[endpoint]))
        try:
            yield process, session, endpoint
        finally:
            session.close()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


@pytest.fixture
def service():
    with running() as started:
        yield started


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


def processes(pid: int) -> list[int]:
    """``pid`` and its descendants."""
    found, todo = [], [pid]
    while todo:
        current = todo.pop()
        found.append(current)
        with contextlib.suppress(OSError):
            for task in os.listdir(f"/proc/{current}/task"):
                with open(f"/proc/{current}/task/{task}/children") as children:
                    todo.extend(int(child) for child in children.read().split())
    return found


def resident(pid: int) -> int:
    """Resident bytes of ``pid`` and its descendants (shared pages counted in each)."""
    total = 0
    for current in processes(pid):
        with contextlib.suppress(OSError), open(f"/proc/{current}/statm") as statm:
            total += int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    return total


def all_gone(pids: list[int], within: float = 5.0) -> bool:
    """Have the processes ``pids`` ended (exited or zombies) within ``within`` s?"""
    end = time.monotonic() + within
    while time.monotonic() < end:
        alive = []
        for pid in pids:
            with contextlib.suppress(OSError), open(f"/proc/{pid}/stat") as stat:
                if stat.read().rsplit(")", 1)[1].split()[0] not in "ZX":
                    alive.append(pid)
        if not alive:
            return True
        time.sleep(0.05)
    return False


class PeakMemory(threading.Thread):
    """Samples :func:`resident` every 10 ms until stopped; ``peak`` is the largest."""

    def __init__(self, pid: int):
        super().__init__(daemon=True)
        self.pid, self.peak, self.done = pid, 0, threading.Event()

    def run(self):
        while not self.done.wait(0.01):
            self.peak = max(self.peak, resident(self.pid))


def still_serving(session, expected):
    """A valid request answered as before, within 50 ms."""
    ok, reply, wall_ms = request(session, VALID, key="test/plan", timeout=5.0)
    assert ok and reply["controls"] == expected["controls"]
    assert wall_ms < 50, wall_ms


def test_serve_answers_hostile_requests_with_errors_and_stays_available():
    with running("--deadline", "2") as (process, session, _):
        memory = PeakMemory(process.pid)
        memory.start()
        try:
            ok, expected, _ = ask(session, VALID)
            assert ok
            for payload, start, gist in HOSTILE:
                ok, reply, _ = request(session, payload, key="test/plan", timeout=10.0)
                assert not ok and reply["error"].startswith(start), reply
                assert gist in reply["error"] and "\n" not in reply["error"]
                still_serving(session, expected)
            # Larger than Zenoh takes (twice --max-bytes): dropped before it reaches us.
            with pytest.raises(TimeoutError):
                request(session, b" " * (40 * 2**20), key="test/plan", timeout=3.0)
            still_serving(session, expected)

            # Past the deadline: while it is planned, a client gets TimeoutError, not an
            # error of decoding, and a full queue refuses at once.
            slow = []
            asking = threading.Thread(
                target=lambda: slow.append(
                    (*request(session, SLOW, key="test/plan", timeout=30), time.perf_counter())
                )
            )
            asking.start()
            time.sleep(0.5)
            with pytest.raises(TimeoutError):
                request(session, VALID, key="test/plan", timeout=0.5)
            payload = json.dumps(VALID).encode()
            answers = []  # (arrival time, ok, reply) of QUEUE more requests

            def arrived(reply):
                body = json.loads(bytes((reply.ok or reply.err).payload))
                answers.append((time.perf_counter(), reply.ok is not None, body))

            for _ in range(QUEUE):
                session.get("test/plan", arrived, payload=payload, timeout=30.0)
            asking.join(timeout=20)
            ok, reply, wall_ms, replied = slow[0]
            assert not ok and reply["error"].startswith(
                "deadline: planning this request took more than 2 s (--deadline)"
            ), reply
            assert 2e3 <= wall_ms < 4e3
            end = time.monotonic() + 10
            while len(answers) < QUEUE and time.monotonic() < end:
                time.sleep(0.01)
            served = [(at, body) for at, ok, body in answers if ok]
            assert len(served) == QUEUE - 1  # one place: the timed-out request's
            assert all(body["controls"] == expected["controls"] for _, body in served)
            # The first of them behind the timed-out one, answered by the warm standby.
            assert min(at for at, _ in served) - replied < 0.05
            refused = [body for at, ok, body in answers if not ok]
            assert refused == [{"error": f"busy: {QUEUE} requests are waiting; try later"}]
            still_serving(session, expected)
        finally:
            memory.done.set()
            memory.join()
        assert memory.peak < 2**30, memory.peak
        workers = processes(process.pid)[1:]
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=10) == 0
        assert "refused 1 (busy)" in process.stderr.read()
        assert len(workers) >= 2 and all_gone(workers)


def test_serve_abandons_a_request_past_its_memory_limit():
    with running("--deadline", "60") as (process, session, _):
        memory = PeakMemory(process.pid)
        memory.start()
        try:
            ok, expected, _ = ask(session, VALID)
            ok, reply, _ = request(session, HUNGRY, key="test/plan", timeout=60.0)
            assert not ok and reply["error"].startswith(
                "memory: planning this request took more than 512 MiB (--max-memory)"
            ), reply
            still_serving(session, expected)
        finally:
            memory.done.set()
            memory.join()
        assert memory.peak < 2**30, memory.peak


def test_the_workers_die_with_a_killed_service():
    with running() as (process, session, _):
        assert ask(session, VALID)[0]
        workers = processes(process.pid)[1:]
        # One of them busy: an idle worker would end anyway, when its pipe closes.
        session.get("test/plan", payload=json.dumps(SLOW).encode(), timeout=30.0)
        time.sleep(1.0)
        process.kill()
        process.wait()
        time.sleep(1.0)
        assert len(workers) >= 2 and all_gone(workers)
