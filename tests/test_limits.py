"""The bounds on a planning request from outside (safetrack.limits) and the service's
request handling without Zenoh: every hostile request an error naming the field, never
an exception; the worker pool abandoning a request past its deadline or memory limit."""

import json
import os
import subprocess
import sys
import threading
import time

import pytest
from hostile import HOSTILE, SLOW, VALID

from safetrack.errors import InputError
from safetrack.limits import (
    MAX_DEPTH,
    Limits,
    check_counts,
    check_work,
    nesting_depth,
    parse_json,
    read_problem,
)
from safetrack.service import Workers, answer

LIMITS = Limits()


@pytest.mark.parametrize(
    ("text", "depth"),
    [
        (b"1", 0),
        (b"[]", 1),
        (b'{"a": [[1, 2], {"b": []}]}', 4),
        (b'{"a[[[[": "]]]{{{", "b": "\\"[[[["}', 1),  # brackets in strings, an escaped quote
        (b"[" * 100_000, 100_000),
        (b'{"a":' * 100_000, 100_000),
    ],
)
def test_nesting_depth_counts_brackets_outside_strings(text, depth):
    assert nesting_depth(text) == depth


def test_a_problem_file_is_well_within_the_depth_limit():
    assert nesting_depth(json.dumps(VALID).encode()) == 5 < MAX_DEPTH


@pytest.mark.parametrize(("payload", "start", "gist"), HOSTILE, ids=lambda v: str(v)[:40])
def test_a_hostile_request_is_an_error_reply_naming_what_failed(payload, start, gist):
    ok, reply = answer(payload)
    message = json.loads(reply)["error"]
    assert not ok and message.startswith(start) and gist in message, message
    assert "\n" not in message and "NaN" not in reply.decode()


def test_a_valid_request_is_answered_and_its_reply_is_strict_json():
    ok, reply = answer(json.dumps(VALID).encode())
    result = json.loads(reply, parse_constant=lambda name: pytest.fail(name))
    assert ok and result["status"] == "ok" and len(result["controls"]) == 10


def test_a_failure_of_ours_is_an_error_reply_naming_it():
    # A real failure: the memory a request needs, under an address-space limit.
    script = """
import json, resource, sys
from hostile import SLOW
from safetrack.planning import load_problem, warm_up
from safetrack.service import _WARM_PROBLEM, answer
warm_up(load_problem(_WARM_PROBLEM))
size = int(open("/proc/self/statm").read().split()[0]) * 4096
resource.setrlimit(resource.RLIMIT_AS, (size + 150 * 2**20, resource.RLIM_INFINITY))
sys.stdout.write(answer(json.dumps(SLOW).encode())[1].decode())
"""
    done = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)},
    )
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["error"].startswith("planning failed: MemoryError: ")


def test_the_counts_are_checked_before_validation():
    # A covariance nobody could validate cheaply is never looked at.
    data = {"robots": {"mean": [[0.0, 0.0]] * 5, "cov": "x" * 10}, "targets": {}}
    with pytest.raises(InputError, match=r"^p: robots.mean: 5 robots; at most 4"):
        check_counts(data, Limits(robots=4), "p")
    check_counts({"robots": [], "targets": None}, LIMITS, "p")  # not its to judge


@pytest.mark.parametrize(
    ("kind", "n", "c", "allowed"),
    [
        ("greedy", 200, 64, True),
        ("greedy", 2000, 600, False),
        ("exhaustive", 6, 9, True),  # 531441
        ("exhaustive", 7, 9, False),  # 4782969
        ("exhaustive", 200, 1, True),  # one joint input
        ("exhaustive", 200, 64, False),
        ("random", 200, 64, True),
        ("nlp", 200, 64, True),  # bounded by the service's deadline and memory limit
    ],
)
def test_the_work_a_planner_would_do_is_bounded(kind, n, c, allowed):
    if allowed:
        check_work(kind, n, c, LIMITS, "p")
    else:
        with pytest.raises(InputError, match="--max-evaluations"):
            check_work(kind, n, c, LIMITS, "p")


def test_limits_are_settable():
    payload = json.dumps(VALID).encode()
    for limits, message in [
        (Limits(robots=9), "robots.mean: 10 robots; at most 9"),
        (Limits(targets=9), "targets.mean: 10 targets; at most 9"),
        (Limits(candidates=8), "9 inputs per robot"),
        (Limits(evaluations=89), "greedy's 10 x 9 objective evaluations; at most 89"),
        (Limits(bytes=len(payload) - 1), f"{len(payload)} bytes; at most {len(payload) - 1}"),
    ]:
        with pytest.raises(InputError, match=message):
            read_problem(payload, limits)
    problem, data = read_problem(payload, LIMITS)
    assert problem.belief.n_robots == 10 and data == VALID


def test_parse_json_keeps_what_json_would():
    assert parse_json(b'{"a": [1, -2, 3.5, 12345678901234567890]}', LIMITS, "p") == {
        "a": [1, -2, 3.5, 12345678901234567890]
    }


# --- the worker pool: real spawned processes --------------------------------------------


def test_workers_abandon_a_request_past_its_deadline_and_serve_on():
    pool = Workers(LIMITS, deadline=1.0, memory=2**40, count=1)
    try:
        pool.wait_ready()
        expected = json.loads(answer(json.dumps(VALID).encode())[1])
        ok, reply = pool.answer(json.dumps(VALID).encode())
        assert ok and json.loads(reply)["controls"] == expected["controls"]
        first = pool.workers[0].process
        start = time.perf_counter()
        ok, reply = pool.answer(json.dumps(SLOW).encode())
        assert time.perf_counter() - start < 3.0
        assert not ok and json.loads(reply)["error"].startswith(
            "deadline: planning this request took more than 1 s (--deadline)"
        )
        assert not first.is_alive() and pool.workers[0].process is not first
        ok, reply = pool.answer(json.dumps(VALID).encode())  # the replacement, warmed up
        assert ok and json.loads(reply)["controls"] == expected["controls"]
    finally:
        pool.close()
    assert not any(worker.process.is_alive() for worker in pool.workers)


def test_workers_abandon_a_request_past_its_memory_limit():
    pool = Workers(LIMITS, deadline=60.0, memory=64 * 2**20, count=1)  # below a warm worker
    try:
        pool.wait_ready()
        ok, reply = pool.answer(json.dumps(SLOW).encode())
        assert not ok and json.loads(reply)["error"].startswith(
            "memory: planning this request took more than 64 MiB (--max-memory)"
        )
    finally:
        pool.close()


def test_a_worker_that_dies_is_an_error_reply_and_replaced():
    pool = Workers(LIMITS, deadline=60.0, memory=2**40, count=2)
    try:
        pool.wait_ready()
        replies = []
        asking = threading.Thread(
            target=lambda: replies.append(pool.answer(json.dumps(SLOW).encode()))
        )
        asking.start()
        time.sleep(0.5)
        busy = pool.workers[0].process
        busy.kill()
        asking.join(timeout=10)
        ok, reply = replies[0]
        assert not ok and json.loads(reply)["error"].startswith("planning: the worker died")
        ok, reply = pool.answer(json.dumps(VALID).encode())  # the standby
        assert ok and pool.workers[0].process is not busy
    finally:
        pool.close()
