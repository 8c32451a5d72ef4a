"""`safetrack serve`: a warm planning service on Zenoh (extra ``team``).

A long-running Zenoh queryable on key ``safetrack/plan`` [--key]: a query's payload is a
planning problem as `safetrack plan` reads it (JSON, docs/reference.md 4), the reply the
JSON `safetrack plan` prints (without ``startup_ms``: the kernels were loaded once, at
start). A payload that is not JSON or not a valid problem gets an error reply, one line
naming the field, and the service keeps serving. The session listens on
``tcp/127.0.0.1:7447`` [--listen] with multicast scouting off; a client connects to that
endpoint (``examples/plan_client.py``). Ctrl-C or SIGTERM ends it cleanly: the queryable
and the session are closed, the port freed.

Queries are handed from Zenoh's callback thread to the main thread through a queue, so
that planning runs where signals arrive and one request is served at a time.
"""

from __future__ import annotations

import json
import queue
import signal
import sys
import time

import numpy as np

from safetrack.errors import InputError

DEFAULT_KEY = "safetrack/plan"
DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def answer(payload: bytes) -> tuple[bool, bytes]:
    """(ok, reply bytes) for one request: the plan's JSON, or an error's JSON
    ``{"error": "..."}`` naming the field."""
    from safetrack.planning import get_planner, load_problem

    try:
        try:
            data = json.loads(payload)
        except (json.JSONDecodeError, UnicodeDecodeError) as error:
            raise InputError(f"problem: not valid JSON ({error})") from None
        if not isinstance(data, dict):
            raise InputError("problem: must be a JSON object")
        problem = load_problem(data)
        result = get_planner(problem.planner).plan(problem, np.random.default_rng(problem.seed))
    except InputError as error:
        return False, json.dumps({"error": str(error)}).encode()
    return True, json.dumps(result.to_json()).encode()


def serve(key: str = DEFAULT_KEY, listen: str = DEFAULT_LISTEN, ready=None) -> int:
    """Serve until Ctrl-C or SIGTERM; ``ready(message)`` is called once listening."""
    try:
        import zenoh
    except ImportError:
        raise InputError("serve: needs eclipse-zenoh (pip install 'safetrack[team]')") from None
    from safetrack.planning import load_problem, warm_up
    from safetrack.team.zenoh_transport import session_config

    # Load the compiled kernels before the first request, on a two-robot problem.
    warm_up(load_problem(_WARM_PROBLEM))
    try:
        session = zenoh.open(session_config(listen=[listen]))
    except zenoh.ZError as error:
        raise InputError(f"--listen: cannot listen on {listen} ({error})") from None
    inbox: queue.Queue = queue.Queue()
    queryable = session.declare_queryable(key, lambda query: inbox.put(query))
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    served = 0
    try:
        (ready or _say)(f"serving plans on {key} at {listen} (Ctrl-C to stop)")
        while True:
            try:
                query = inbox.get(timeout=0.2)
            except queue.Empty:
                continue
            with query:  # leaving the block finalises the query: the client's get returns
                payload = query.payload
                ok, reply = answer(b"" if payload is None else bytes(payload))
                served += 1  # counted before the client can have its answer
                if ok:  # express: sent at once, not held back to be batched
                    query.reply(query.key_expr, reply, express=True)
                else:
                    query.reply_err(reply)
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        queryable.undeclare()
        session.close()
    _say(f"stopped after {served} request(s)")
    return 0


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def _say(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


# A two-robot, one-target problem: loading the kernels on it costs no more than on any.
_WARM_PROBLEM = {
    "robots": {"mean": [[0.0, 0.0], [3.0, 0.0]], "cov": np.eye(4).tolist()},
    "targets": {"mean": [[1.0, 1.0]], "cov": [np.eye(2).tolist()]},
    "planner": {"kind": "greedy", "candidates": {"magnitude": 1.0}},
}


def request(session, problem: dict | bytes, key: str = DEFAULT_KEY, timeout: float = 10.0):
    """One request from a client ``session``: (ok, the decoded JSON reply, the wall time in
    ms from sending to the decoded reply; the payload's encoding is not counted)."""
    payload = problem if isinstance(problem, bytes) else json.dumps(problem).encode()
    start = time.perf_counter()
    for reply in session.get(key, payload=payload, timeout=timeout, express=True):
        ok = reply.ok is not None
        body = reply.ok.payload if ok else reply.err.payload
        return ok, json.loads(bytes(body)), 1e3 * (time.perf_counter() - start)
    raise TimeoutError(f"no reply on {key} within {timeout} s")
