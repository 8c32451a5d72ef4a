"""`safetrack serve`: a warm planning service on Zenoh (extra ``team``).

A long-running Zenoh queryable on key ``safetrack/plan`` [--key]: a query's payload is a
planning problem as `safetrack plan` reads it (JSON, docs/reference.md 4), the reply the
JSON `safetrack plan` prints (without ``startup_ms``: the kernels were loaded once, at
start). A request beyond the limits (:mod:`safetrack.limits`), not JSON or not a valid
problem gets an error reply, one line naming the field, and the service keeps serving.
The session listens on ``tcp/127.0.0.1:7447`` [--listen] with multicast scouting off; a
client connects to that endpoint (``examples/plan_client.py``). Ctrl-C or SIGTERM ends
it cleanly: the queryable, the session and the workers are closed, the port freed.

Queries are handed from Zenoh's callback thread to the main thread through a bounded
queue (a query arriving when it is full is refused at once), and one request is served at
a time. Planning runs in warm worker processes (:class:`Workers`), where it can be
abandoned: a request past its deadline or its memory limit has its worker killed and gets
an error reply, and a warm standby takes the next request while a replacement warms up.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import sys
import time

from safetrack.errors import InputError
from safetrack.limits import Limits

DEFAULT_KEY = "safetrack/plan"
DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
DEFAULT_DEADLINE = 5.0  # s of planning a request may take
DEFAULT_MEMORY = 512 * 2**20  # resident bytes a worker may reach while planning
DEFAULT_WORKERS = 2  # warm processes: one plans, one stands by
DEFAULT_LIMITS = Limits()
QUEUE = 8  # requests waiting while one is served; more are refused


def error_reply(message: str) -> bytes:
    return json.dumps({"error": message}).encode()


def answer(payload: bytes, limits: Limits = DEFAULT_LIMITS) -> tuple[bool, bytes]:
    """(ok, reply bytes) for one request: the plan's JSON, or an error's JSON
    ``{"error": "..."}`` naming the field, or for a failure of ours what failed."""
    import numpy as np

    from safetrack.limits import dumps, overflow_named, plan_json, read_problem
    from safetrack.planning import get_planner

    try:
        problem, data = read_problem(payload, limits)
        # A scale that overflows is reported (plan_json, overflow_named), not warned about.
        with np.errstate(all="ignore"), overflow_named(data, "problem"):
            result = get_planner(problem.planner).plan(problem, np.random.default_rng(problem.seed))
        return True, dumps(plan_json(result, data, "problem")).encode()
    except InputError as error:
        return False, error_reply(str(error))
    except Exception as error:  # noqa: BLE001 - the service outlives any one request
        text = " ".join(str(error).split())[:200]
        return False, error_reply(f"planning failed: {type(error).__name__}: {text}")


# A two-robot, one-target problem: loading the kernels on it costs no more than on any.
_WARM_PROBLEM = {
    "robots": {
        "mean": [[0.0, 0.0], [3.0, 0.0]],
        "cov": [[1.0 if i == j else 0.0 for j in range(4)] for i in range(4)],
    },
    "targets": {"mean": [[1.0, 1.0]], "cov": [[[1.0, 0.0], [0.0, 1.0]]]},
    "planner": {"kind": "greedy", "candidates": {"magnitude": 1.0}},
}


def _work(connection, limits: Limits, parent: int) -> None:
    """A worker process: warm up, say ``ready``, then answer requests until the pipe
    closes."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the service stops its workers itself
    _die_with(parent)
    from safetrack.planning import load_problem, warm_up

    warm_up(load_problem(_WARM_PROBLEM))
    connection.send_bytes(b"ready")
    while True:
        try:
            payload = connection.recv_bytes()
        except (EOFError, OSError):
            return
        ok, reply = answer(payload, limits)
        connection.send_bytes((b"1" if ok else b"0") + reply)


def _die_with(parent: int) -> None:
    """On Linux, have the kernel kill this process when the service (``parent``) dies,
    so that a request being planned does not outlive it."""
    if sys.platform.startswith("linux"):
        import ctypes

        ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:  # it died before the line above
        os._exit(0)


class _Worker:
    def __init__(self, context, limits: Limits):
        self.connection, child = context.Pipe()
        self.process = context.Process(target=_work, args=(child, limits, os.getpid()), daemon=True)
        self.process.start()
        child.close()
        self.ready = False

    def rss(self) -> int:
        """Resident bytes (0 where /proc is not there)."""
        try:
            with open(f"/proc/{self.process.pid}/statm") as statm:
                return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
        except (OSError, ValueError, IndexError):
            return 0

    def stop(self) -> None:
        self.connection.close()
        self.process.kill()
        self.process.join()


class Workers:
    """``count`` warm planning processes (spawned): one plans a request, the others stand
    by. A worker whose request passes ``deadline`` s or ``memory`` resident bytes, or that
    dies, is killed and replaced at once; the request gets an error reply saying which."""

    def __init__(self, limits: Limits, deadline: float, memory: int, count: int):
        import multiprocessing

        self.limits, self.deadline, self.memory = limits, deadline, memory
        self.context = multiprocessing.get_context("spawn")
        self.workers = [_Worker(self.context, limits) for _ in range(count)]

    def _await_ready(self, worker: _Worker, timeout: float | None) -> bool:
        """Is ``worker`` warm (waiting up to ``timeout`` s)? EOFError if it died."""
        if not worker.ready and worker.connection.poll(timeout):
            worker.ready = worker.connection.recv_bytes() == b"ready"
        return worker.ready

    def wait_ready(self) -> None:
        """Until every worker has warmed up; InputError if one cannot."""
        for worker in self.workers:
            try:
                self._await_ready(worker, None)
            except (EOFError, OSError):
                worker.process.join()
                raise InputError(
                    f"serve: a planning worker failed to start (exit code "
                    f"{worker.process.exitcode}; its message is above)"
                ) from None

    def _warm(self) -> _Worker:
        """A warm worker: the first ready one, else the first to become ready (one that
        dies warming up is replaced)."""
        from multiprocessing.connection import wait

        while True:
            for worker in self.workers:
                try:
                    if self._await_ready(worker, 0):
                        return worker
                except (EOFError, OSError):
                    self._replace(worker)
            wait([worker.connection for worker in self.workers])

    def answer(self, payload: bytes) -> tuple[bool, bytes]:
        """(ok, reply bytes) for one request, as :func:`answer` gives them, within the
        deadline and the memory limit."""
        worker = self._warm()
        worker.connection.send_bytes(payload)
        end = time.monotonic() + self.deadline
        while True:
            try:
                if worker.connection.poll(0.005):
                    reply = worker.connection.recv_bytes()
                    return reply[:1] == b"1", reply[1:]
            except (EOFError, OSError):
                self._replace(worker)
                return False, error_reply(
                    f"planning: the worker died (exit code {worker.process.exitcode}); "
                    "the request was abandoned"
                )
            if worker.rss() > self.memory:
                self._replace(worker)
                return False, error_reply(
                    f"memory: planning this request took more than {self.memory >> 20} MiB "
                    "(--max-memory); it was abandoned"
                )
            if time.monotonic() > end:
                self._replace(worker)
                return False, error_reply(
                    f"deadline: planning this request took more than {self.deadline:g} s "
                    "(--deadline); it was abandoned"
                )

    def _replace(self, worker: _Worker) -> None:
        """Kill ``worker`` and start its replacement (before the caller replies, so that
        the next request finds the service free)."""
        worker.stop()
        self.workers[self.workers.index(worker)] = _Worker(self.context, self.limits)

    def close(self) -> None:
        for worker in self.workers:
            worker.stop()


def serve(
    key: str = DEFAULT_KEY,
    listen: str = DEFAULT_LISTEN,
    ready=None,
    limits: Limits = DEFAULT_LIMITS,
    deadline: float = DEFAULT_DEADLINE,
    memory: int = DEFAULT_MEMORY,
    workers: int = DEFAULT_WORKERS,
) -> int:
    """Serve until Ctrl-C or SIGTERM; ``ready(message)`` is called once listening with
    every worker warm."""
    try:
        import zenoh
    except ImportError:
        raise InputError("serve: needs eclipse-zenoh (pip install 'safetrack[team]')") from None
    from safetrack.zenoh_session import session_config

    config = session_config(listen=[listen])
    # Zenoh drops a message larger than this before it reaches us (its default: 1 GiB).
    config.insert_json5("transport/link/rx/max_message_size", str(2 * limits.bytes + 2**16))
    try:
        session = zenoh.open(config)
    except zenoh.ZError as error:
        raise InputError(f"--listen: cannot listen on {listen} ({error})") from None
    try:
        pool = Workers(limits, deadline, memory, workers)
        try:
            pool.wait_ready()
            return _serve(session, key, listen, pool, ready)
        finally:
            pool.close()
    finally:
        session.close()


def _serve(session, key: str, listen: str, pool: Workers, ready) -> int:
    inbox: queue.Queue = queue.Queue(maxsize=QUEUE)
    refused = [0]

    def receive(query) -> None:
        try:
            inbox.put_nowait(query)
        except queue.Full:
            refused[0] += 1
            with query:
                query.reply_err(error_reply(f"busy: {QUEUE} requests are waiting; try later"))

    queryable = session.declare_queryable(key, receive)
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
                ok, reply = pool.answer(b"" if payload is None else bytes(payload))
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
    busy = f", refused {refused[0]} (busy)" if refused[0] else ""
    _say(f"stopped after {served} request(s){busy}")
    return 0


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def _say(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def request(session, problem: dict | bytes, key: str = DEFAULT_KEY, timeout: float = 10.0):
    """One request from a client ``session``: (ok, the decoded JSON reply, the wall time in
    ms from sending to the decoded reply; the payload's encoding is not counted).
    TimeoutError when no reply comes within ``timeout`` s."""
    payload = problem if isinstance(problem, bytes) else json.dumps(problem).encode()
    start = time.perf_counter()
    for reply in session.get(key, payload=payload, timeout=timeout, express=True):
        ok = reply.ok is not None
        body = bytes(reply.ok.payload if ok else reply.err.payload)
        if not ok and body == b"Timeout":  # what Zenoh itself replies when time is up
            break
        return ok, json.loads(body), 1e3 * (time.perf_counter() - start)
    raise TimeoutError(f"no reply on {key} within {timeout} s")
