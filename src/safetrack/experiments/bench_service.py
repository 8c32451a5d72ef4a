"""The service sections of `safetrack bench`: `safetrack serve`'s request-reply time over a
loopback Zenoh session, and what a user of `safetrack plan` waits in a fresh process."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from safetrack.experiments.bench_core import Section, about, benchmark_problem_json, each


def bench_serve(requests: int = 200) -> list[dict]:
    """`safetrack serve` in its own process on a free loopback port; a client session
    here: the median request-reply wall time at N = M = 10 (transport included), and the
    decision's own time the reply reports."""
    import subprocess
    import sys

    import zenoh

    from safetrack.service import request
    from safetrack.zenoh_session import free_port, session_config

    problem = benchmark_problem_json(10, 10)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    server = subprocess.Popen(
        [sys.executable, "-m", "safetrack.cli", "serve", "--listen", endpoint, "--key", "bench"],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        server.stderr.readline()  # "serving plans ..."
        session = zenoh.open(session_config(connect=[endpoint]))
        try:
            for _ in range(50):  # until the link is up
                try:
                    request(session, problem, key="bench", timeout=1.0)
                    break
                except TimeoutError:
                    time.sleep(0.1)
            walls, decisions = [], []
            for _ in range(requests):
                ok, reply, wall_ms = request(session, problem, key="bench")
                walls.append(wall_ms)
                decisions.append(reply["time_ms"])
        finally:
            session.close()
    finally:
        server.terminate()
        server.wait(timeout=10)
    q25, q50, q75 = np.percentile(walls, [25, 50, 75])
    return [
        {
            "section": "serve",
            "N": 10,
            "requests": requests,
            "median_ms": q50,
            "q25_ms": q25,
            "q75_ms": q75,
            "decision_median_ms": float(np.median(decisions)),
        }
    ]


def bench_cold_plan(runs: int = 5) -> list[dict]:
    """`safetrack plan` at N = M = 10 in a fresh process each time: the median wall time a
    user waits, and what the command reports for the kernels' loading and the decision."""
    import subprocess
    import sys
    import tempfile

    walls, startups, decisions = [], [], []
    folder = tempfile.TemporaryDirectory()
    path = Path(folder.name) / "plan-n10m10.json"
    path.write_text(json.dumps(benchmark_problem_json(10, 10)))
    for _ in range(runs + 1):  # the first run may compile the kernels: not counted
        start = time.perf_counter()
        out = subprocess.run(
            [sys.executable, "-m", "safetrack.cli", "plan", str(path)],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        walls.append(time.perf_counter() - start)
        reply = json.loads(out)
        startups.append(reply["startup_ms"])
        decisions.append(reply["time_ms"])
    folder.cleanup()
    return [
        {
            "section": "cold_plan",
            "N": 10,
            "runs": runs,
            "median_wall_s": float(np.median(walls[1:])),
            "median_startup_ms": float(np.median(startups[1:])),
            "median_decision_ms": float(np.median(decisions[1:])),
        }
    ]


def _serve_line(row: dict) -> str:
    return (
        f"serve N={row['N']} request-reply median {row['median_ms']:.2f} ms "
        f"[{row['q25_ms']:.2f}-{row['q75_ms']:.2f}] over {row['requests']} requests "
        f"(the decision itself {row['decision_median_ms']:.2f} ms)"
    )


def _cold_plan_line(row: dict) -> str:
    return (
        f"cold `safetrack plan` N={row['N']}: median wall time of a fresh process "
        f"{row['median_wall_s']:.3f} s over {row['runs']} runs (kernels' loading "
        f"{row['median_startup_ms']:.0f} ms, decision {row['median_decision_ms']:.2f} ms)"
    )


SECTIONS = (
    Section(
        "serve",
        lambda quick: bench_serve(20 if quick else 200),
        each(_serve_line),
        ("serve",),
        about(bench_serve),
    ),
    Section(
        "cold-plan",
        lambda quick: bench_cold_plan(2 if quick else 5),
        each(_cold_plan_line),
        ("cold_plan",),
        about(bench_cold_plan),
    ),
)
