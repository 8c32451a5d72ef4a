"""`safetrack bench`: the speed and quality figures, measured on this machine.

Every timing is the median (with the 25-75 % spread) over repeated runs: the machines
this runs on are small and noisy, so single timings mean little and ratios measured in
the same run mean most.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from safetrack.config import CandidatesConfig, ModelConfig, PlannerConfig
from safetrack.estimation.belief import Belief
from safetrack.io import write_text
from safetrack.models import SystemModel
from safetrack.planning import PlanningProblem, get_planner
from safetrack.planning.candidates import candidate_inputs


def benchmark_problem(n: int, m: int, headings: int = 8, seed: int = 0) -> PlanningProblem:
    """The paper's single-step setting: robots and targets uniform in a 10 m square,
    P_R = I, P_T = 10 I, candidate magnitude 1.5 m."""
    rng = np.random.default_rng(seed)
    planner = PlannerConfig(candidates=CandidatesConfig(magnitude=1.5, headings=headings))
    belief = Belief(
        robot_mean=rng.uniform(0, 10, (n, 2)),
        robot_cov=np.eye(2 * n),
        target_mean=rng.uniform(0, 10, (m, 2)),
        target_cov=np.tile(10 * np.eye(2), (m, 1, 1)),
    )
    model = SystemModel.from_config(ModelConfig())
    return PlanningProblem(belief, model, planner, candidate_inputs(planner.candidates))


def timed(function: Callable[[], object], repeats: int, budget_s: float = 5.0) -> dict:
    """Median and quartiles of ``function``'s wall time in ms over up to ``repeats`` runs
    (fewer if they would exceed ``budget_s``), after one warm-up run."""
    function()
    times = []
    start = time.perf_counter()
    while len(times) < repeats and (len(times) < 3 or time.perf_counter() - start < budget_s):
        t0 = time.perf_counter()
        function()
        times.append(1e3 * (time.perf_counter() - t0))
    q25, q50, q75 = np.percentile(times, [25, 50, 75])
    return {"median_ms": q50, "q25_ms": q25, "q75_ms": q75, "runs": len(times)}


def bench_greedy(sizes=(10, 50), headings=(8,), repeats: int = 30) -> list[dict]:
    """Greedy plan wall time per size and candidate count, batched and one at a time."""
    rows = []
    for n in sizes:
        for k in headings:
            problem = benchmark_problem(n, n, headings=k)
            rng = np.random.default_rng(0)
            batched = get_planner(problem.planner)
            unbatched = get_planner(problem.planner, batched=False)
            fast = timed(lambda p=batched, q=problem, r=rng: p.plan(q, r), repeats)
            slow = timed(lambda p=unbatched, q=problem, r=rng: p.plan(q, r), max(3, repeats // 10))
            rows.append(
                {
                    "section": "greedy",
                    "N": n,
                    "M": n,
                    "candidates": problem.candidates.shape[0],
                    "batched": fast,
                    "one_at_a_time": slow,
                    "speedup": slow["median_ms"] / fast["median_ms"],
                }
            )
    return rows


def bench_greedy_gap(n_problems: int = 200) -> dict:
    """greedy / exhaustive objective over random problems with N <= 3, 9 candidates."""
    ratios = []
    for seed in range(n_problems):
        n = 1 + seed % 3
        problem = benchmark_problem(n, 1 + seed % 4, seed=10_000 + seed)
        rng = np.random.default_rng(seed)
        greedy = get_planner(problem.planner).plan(problem, rng)
        exhaustive_config = problem.planner.model_copy(update={"kind": "exhaustive"})
        exhaustive = get_planner(exhaustive_config).plan(problem, rng)
        ratios.append(greedy.objective / exhaustive.objective)
    ratios = np.array(ratios)
    return {
        "section": "greedy_gap",
        "problems": n_problems,
        "mean_ratio": float(ratios.mean()),
        "worst_ratio": float(ratios.max()),
        "optimal_fraction": float(np.mean(ratios <= 1 + 1e-12)),
    }


def bench_loop(names=("paper-n4m5", "paper-n5m5", "paper-n6m5")) -> list[dict]:
    """Median wall time per loop step, split into plan / safety / estimate."""
    from safetrack.config import load_scenario
    from safetrack.sim.loop import run_scenario

    rows = []
    for name in names:
        metrics = run_scenario(load_scenario(name)).metrics[1:]
        row = {"section": "loop", "scenario": name, "steps": len(metrics)}
        for part in ("plan_ms", "safety_ms", "estimate_ms"):
            row[part] = float(np.median([m[part] for m in metrics]))
        rows.append(row)
    return rows


def bench_quadrotor(steps: int = 10) -> list[dict]:
    """Simulated seconds per wall second of the quadrotor backend (the whole loop)."""
    from safetrack.config import load_scenario
    from safetrack.sim.loop import run_scenario

    rows = []
    for name in ("paper-n4m5", "paper-n5m5", "paper-n6m5"):
        scenario = load_scenario(name, backend="quadrotor", steps=steps)
        start = time.perf_counter()
        run_scenario(scenario)
        wall = time.perf_counter() - start
        rows.append(
            {
                "section": "quadrotor",
                "scenario": name,
                "simulated_s": steps * scenario.dt,
                "wall_s": wall,
                "real_time_factor": steps * scenario.dt / wall,
                "physics_hz": scenario.quadrotor.physics_hz,
            }
        )
    return rows


def bench_safety(episodes: int = 200, steps: int = 30) -> list[dict]:
    """Random closed-loop episodes with margins on (kappa = 2) and off (kappa = 0)."""
    from safetrack.experiments.episodes import safety_statistics

    return [
        {"section": "safety", **safety_statistics(episodes, steps, kappa)} for kappa in (2.0, 0.0)
    ]


def format_rows(rows: list[dict]) -> str:
    lines = []
    for row in rows:
        if row["section"] == "greedy":
            b, s = row["batched"], row["one_at_a_time"]
            lines.append(
                f"greedy N=M={row['N']:<4} C={row['candidates']:<3} "
                f"batched {b['median_ms']:9.3f} ms [{b['q25_ms']:.3f}-{b['q75_ms']:.3f}]  "
                f"one-at-a-time {s['median_ms']:10.2f} ms  speedup {row['speedup']:7.1f}x"
            )
        elif row["section"] == "greedy_gap":
            lines.append(
                f"greedy/exhaustive over {row['problems']} problems (N<=3, 9 candidates): "
                f"mean {row['mean_ratio']:.5f}, worst {row['worst_ratio']:.5f}, "
                f"optimal in {100 * row['optimal_fraction']:.1f} %"
            )
        elif row["section"] == "loop":
            lines.append(
                f"loop {row['scenario']:11s} median per step: plan {row['plan_ms']:.2f} ms, "
                f"safety {row['safety_ms']:.2f} ms, estimate {row['estimate_ms']:.2f} ms"
            )
        elif row["section"] == "quadrotor":
            lines.append(
                f"quadrotor {row['scenario']:11s} {row['simulated_s']:.0f} s simulated in "
                f"{row['wall_s']:.1f} s: {row['real_time_factor']:.2f} simulated s per wall s "
                f"(physics {row['physics_hz']} Hz)"
            )
        elif row["section"] == "safety":
            pct = {k: 100 * v / row["steps"] for k, v in row.items() if isinstance(v, int)}
            lines.append(
                f"safety kappa={row['kappa']:g}: {row['episodes']} episodes, {row['steps']} "
                f"steps; current estimate inside the safe set in {row['safe_now']} steps, "
                f"planned violations there: {row['covered_violations']}; NaN steps {row['nan']}"
            )
            for kind, label in (("est", "estimate"), ("true", "truth")):
                lines.append(
                    f"    {label:8s}: closer than d_min {pct[kind + '_closer']:5.1f} % of steps, "
                    f"by > 0.5 m {pct[kind + '_closer_by_0.5']:5.1f} %, disconnected "
                    f"{pct[kind + '_disconnected']:5.1f} %"
                )
            lines.append(
                f"    min true distance after step 3: {row['min_true_distance_after_3']:.2f} m"
            )
    return "\n".join(lines)


SECTIONS = {
    "greedy": lambda quick: bench_greedy(
        sizes=(10,) if quick else (10, 50), repeats=5 if quick else 30
    ),
    "gap": lambda quick: [bench_greedy_gap(20 if quick else 200)],
    "loop": lambda quick: bench_loop(
        ("paper-n4m5",) if quick else ("paper-n4m5", "paper-n5m5", "paper-n6m5")
    ),
    "quadrotor": lambda quick: bench_quadrotor(2 if quick else 10),
    "safety": lambda quick: bench_safety(10 if quick else 200, 10 if quick else 30),
}


def run_bench(sections: list[str], quick: bool = False, out: str | Path | None = None) -> str:
    rows: list[dict] = []
    for name in sections:
        rows.extend(SECTIONS[name](quick))
    if out is not None:
        write_text(out, json.dumps(rows, indent=1))
    return format_rows(rows)
