"""The centralized sections of `safetrack bench`: the greedy planner's speed and its gap to
exhaustive search, the safety filter, one loop step, the paper's settings on both backends,
the estimators' consistency, the quadrotor backend's speed and fidelity, and random
episodes with and without margins."""

from __future__ import annotations

import time

import numpy as np

from safetrack.experiments.bench_core import (
    Section,
    about,
    benchmark_problem,
    each,
    safe_grid,
    timed,
)
from safetrack.planning import get_planner


def bench_greedy(
    sizes=(5, 10, 20, 50, 100, 200), headings=(8, 16), repeats: int = 30, baseline_up_to: int = 20
) -> list[dict]:
    """Greedy plan wall time per size and candidate count (zero + `headings`), batched,
    and up to ``baseline_up_to`` robots also one candidate at a time through the EKF's
    own covariance update (the paper's Algorithm 1 as written), in the same run."""
    rows = []
    for n in sizes:
        for k in headings:
            problem = benchmark_problem(n, n, headings=k)
            rng = np.random.default_rng(0)
            batched = get_planner(problem.planner)
            budget = 5.0 if n <= 50 else 30.0
            fast = timed(lambda p=batched, q=problem, r=rng: p.plan(q, r), repeats, budget)
            row = {
                "section": "greedy",
                "N": n,
                "M": n,
                "candidates": problem.candidates.shape[0],
                "batched": fast,
            }
            if n <= baseline_up_to:
                unbatched = get_planner(problem.planner, batched=False)
                slow = timed(lambda p=unbatched, q=problem, r=rng: p.plan(q, r), 5)
                row.update(one_at_a_time=slow, speedup=slow["median_ms"] / fast["median_ms"])
            rows.append(row)
    return rows


def growth_exponent(rows: list[dict], candidates: int, min_n: int = 20) -> float:
    """The slope of log(median time) against log(N) for N >= min_n."""
    points = [
        (r["N"], r["batched"]["median_ms"])
        for r in rows
        if r["section"] == "greedy" and r["candidates"] == candidates and r["N"] >= min_n
    ]
    if len(points) < 2:
        return float("nan")
    n, t = np.log(np.array(points)).T
    return float(np.polyfit(n, t, 1)[0])


def bench_qp(sizes=(5, 10, 20, 50), repeats: int = 50) -> list[dict]:
    """The safety filter (CBF-QP with Clarabel, margins, backtracking) per team size."""
    from safetrack.config import SafetyConfig
    from safetrack.safety.cbf import SafetyFilter

    rows = []
    for n in sizes:
        rng = np.random.default_rng(n)
        positions = safe_grid(n)
        cov = 0.05 * np.eye(2 * n)
        u_des = rng.uniform(-1.5, 1.5, (n, 2))
        safety = SafetyFilter(SafetyConfig(), u_max=1.0)
        result = safety.filter(positions, cov, u_des)
        stats = timed(lambda s=safety, p=positions, c=cov, u=u_des: s.filter(p, c, u), repeats)
        rows.append(
            {
                "section": "qp",
                "N": n,
                "status": result.status.value,
                "mode": result.mode.value,
                **stats,
            }
        )
    return rows


def bench_step(sizes=(5, 20, 100), steps: int = 6) -> list[dict]:
    """One full loop step (plan + safety + estimate) at N = M, median over the steps after
    the first (which starts from the poor prior)."""
    from safetrack.config import Scenario, validate
    from safetrack.sim.loop import run_scenario

    rows = []
    for n in sizes:
        rng = np.random.default_rng(n)
        positions = safe_grid(n)
        data = {
            "name": f"bench-n{n}",
            "steps": steps,
            "robots": {"initial": positions.tolist(), "initial_cov": 1.0},
            "targets": {
                "initial": (positions.mean(0) + rng.uniform(-5, 5, (n, 2))).tolist(),
                "initial_cov": 10.0,
            },
        }
        metrics = run_scenario(validate(Scenario, data, "bench")).metrics[2:]
        parts = {
            p: float(np.median([m[p] for m in metrics]))
            for p in ("plan_ms", "safety_ms", "estimate_ms")
        }
        total = float(
            np.median([m["plan_ms"] + m["safety_ms"] + m["estimate_ms"] for m in metrics])
        )
        rows.append(
            {
                "section": "step",
                "N": n,
                "M": n,
                "total_ms": total,
                **parts,
                "qp_share": parts["safety_ms"] / total,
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


def bench_loop(
    names=("paper-n4m5", "paper-n5m5", "paper-n6m5"),
    backend: str = "kinematic",
    steps: int | None = None,
) -> list[dict]:
    """The paper's settings: median wall time per loop step (plan / safety / estimate)
    and the headline safety and tracking figures of the run."""
    from safetrack.config import load_scenario
    from safetrack.sim.loop import run_scenario

    rows = []
    for name in names:
        result = run_scenario(load_scenario(name, backend=backend, steps=steps))
        metrics = result.metrics[1:]
        row = {"section": "loop", "scenario": name, "backend": backend, "steps": len(metrics)}
        for part in ("plan_ms", "safety_ms", "estimate_ms"):
            row[part] = float(np.median([m[part] for m in metrics]))
        row.update(  # safety from step 1 (the robots sense before moving)
            min_lambda2_true=min(m["lambda2_true"] for m in metrics),
            min_lambda2_est=min(m["lambda2_est"] for m in metrics),
            min_dist_true=min(m["min_dist_true"] for m in metrics),
            min_dist_est=min(m["min_dist_est"] for m in metrics),
            min_dist_true_step1=metrics[0]["min_dist_true"],
            prior_sq_err_targets=result.metrics[0]["sq_err_targets"],
            max_sq_err_targets_after_10=max(m["sq_err_targets"] for m in result.metrics[10:]),
            final_sq_err_robots=result.metrics[-1]["sq_err_robots"],
            final_sq_err_targets=result.metrics[-1]["sq_err_targets"],
            relaxed=sum(m["qp_status"] == "relaxed" for m in metrics),
            fallbacks=result.fallbacks,
        )
        rows.append(row)
    return rows


def bench_quadrotor(steps: int = 10, fidelity_steps: int = 50) -> list[dict]:
    """Simulated seconds per wall second of the quadrotor backend (the whole loop) with
    each integrator, and the two integrators' flights compared on paper-n6m5."""
    from safetrack.config import load_scenario
    from safetrack.sim.loop import run_scenario
    from safetrack.sim.quadrotor import QuadrotorRobots

    def with_integrator(scenario, integrator, workers=1):
        quad = scenario.quadrotor.model_copy(update={"integrator": integrator, "workers": workers})
        return scenario.model_copy(update={"quadrotor": quad})

    rows = []
    for name in ("paper-n4m5", "paper-n5m5", "paper-n6m5"):
        for integrator, workers in (("rk4", 1), ("rk4", 2), ("rk45", 1)):
            scenario = with_integrator(
                load_scenario(name, backend="quadrotor", steps=steps), integrator, workers
            )
            start = time.perf_counter()  # the workers' start-up (spawn, imports) included
            run_scenario(scenario)
            wall = time.perf_counter() - start
            rows.append(
                {
                    "section": "quadrotor",
                    "scenario": name,
                    "integrator": integrator,
                    "workers": workers,
                    "simulated_s": steps * scenario.dt,
                    "wall_s": wall,
                    "real_time_factor": steps * scenario.dt / wall,
                    "physics_hz": scenario.quadrotor.physics_hz,
                }
            )
    base = load_scenario("paper-n6m5", backend="quadrotor", steps=fidelity_steps)
    runs = {i: run_scenario(with_integrator(base, i)) for i in ("rk4", "rk45")}
    # The integrators alone: the rk45 run's inputs flown open loop by both, without motor
    # noise (in closed loop a millimetre can flip a discrete planning decision, after which
    # the runs are different runs, not different integrations).
    quiet = base.quadrotor.model_copy(update={"motor_noise_std": 0.0})
    flights = {}
    for integrator in ("rk4", "rk45"):
        scenario = base.model_copy(
            update={"quadrotor": quiet.model_copy(update={"integrator": integrator})}
        )
        robots = QuadrotorRobots(runs["rk45"].true_robots[0], scenario)
        rng = np.random.default_rng(0)
        for u in runs["rk45"].u:
            robots.advance(u, rng)
        flights[integrator] = np.array(robots.history_3d)
    closed = {i: r.backend_metrics["positions_3d"] for i, r in runs.items()}
    row = {
        "section": "quadrotor_fidelity",
        "scenario": base.name,
        "steps": fidelity_steps,
        "max_position_difference_m": float(np.abs(flights["rk4"] - flights["rk45"]).max()),
        "closed_loop_max_position_difference_m": float(
            np.abs(closed["rk4"] - closed["rk45"]).max()
        ),
        "closed_loop_same_inputs": bool(np.array_equal(runs["rk4"].u, runs["rk45"].u)),
    }
    for integrator, result in runs.items():
        metrics = result.metrics[1:]
        row[integrator] = {
            "min_dist_true": min(m["min_dist_true"] for m in metrics),
            "min_lambda2_true": min(m["lambda2_true"] for m in metrics),
            "final_sq_err_targets": result.metrics[-1]["sq_err_targets"],
            "final_sq_err_robots": result.metrics[-1]["sq_err_robots"],
            "tracking_error_max_m": result.backend_metrics["summary"]["tracking_error_max_m"],
        }
    rows.append(row)
    return rows


def bench_nees(episodes: int = 40, steps: int = 30) -> list[dict]:
    """Consistency of the two estimators: mean NEES per dimension (1 = consistent) and
    mean squared errors after step 5, over the paper settings and random episodes."""
    from safetrack.config import load_scenario
    from safetrack.experiments.episodes import random_episode
    from safetrack.sim.loop import run_scenario

    rows = []
    for estimator in ("decoupled", "joint"):
        scenarios = [load_scenario(name) for name in ("paper-n4m5", "paper-n5m5", "paper-n6m5")]
        scenarios += [random_episode(seed, steps, 2.0) for seed in range(episodes)]
        values = {k: [] for k in ("nees_robots", "nees_targets", "sq_err_robots", "sq_err_targets")}
        start = time.perf_counter()
        for scenario in scenarios:
            model = scenario.model.model_copy(update={"estimator": estimator})
            for row in run_scenario(scenario.model_copy(update={"model": model})).metrics[5:]:
                for key in values:
                    values[key].append(row[key])
        rows.append(
            {
                "section": "nees",
                "estimator": estimator,
                "runs": len(scenarios),
                "wall_s": time.perf_counter() - start,
                **{f"mean_{k}": float(np.mean(v)) for k, v in values.items()},
            }
        )
    return rows


def bench_safety(episodes: int = 200, steps: int = 30) -> list[dict]:
    """Random closed-loop episodes with margins on (kappa = 2) and off (kappa = 0)."""
    from safetrack.experiments.episodes import safety_statistics

    return [
        {"section": "safety", **safety_statistics(episodes, steps, kappa)} for kappa in (2.0, 0.0)
    ]


def _greedy_line(row: dict) -> str:
    lines: list[str] = []
    b = row["batched"]
    line = (
        f"greedy N=M={row['N']:<4} C={row['candidates']:<3} "
        f"batched {b['median_ms']:10.3f} ms [{b['q25_ms']:.3f}-{b['q75_ms']:.3f}] "
        f"({b['runs']} runs)"
    )
    if "one_at_a_time" in row:
        s = row["one_at_a_time"]
        line += f"  one-at-a-time (EKF) {s['median_ms']:9.2f} ms"
        line += f"  speedup {row['speedup']:6.1f}x"
    lines.append(line)
    return "\n".join(lines)


def _qp_line(row: dict) -> str:
    return (
        f"safety QP N={row['N']:<3} median {row['median_ms']:.3f} ms "
        f"[{row['q25_ms']:.3f}-{row['q75_ms']:.3f}] ({row['status']}, {row['mode']})"
    )


def _step_line(row: dict) -> str:
    return (
        f"loop step N=M={row['N']:<4} median {row['total_ms']:.2f} ms: plan "
        f"{row['plan_ms']:.2f}, safety {row['safety_ms']:.2f} "
        f"({100 * row['qp_share']:.0f} %), estimate {row['estimate_ms']:.2f}"
    )


def _greedy_gap_line(row: dict) -> str:
    return (
        f"greedy/exhaustive over {row['problems']} problems (N<=3, 9 candidates): "
        f"mean {row['mean_ratio']:.5f}, worst {row['worst_ratio']:.5f}, "
        f"optimal in {100 * row['optimal_fraction']:.1f} %"
    )


def _loop_line(row: dict) -> str:
    lines: list[str] = []
    lines.append(
        f"{row['backend']} {row['scenario']:11s} median per step: plan "
        f"{row['plan_ms']:.2f} ms, safety {row['safety_ms']:.2f} ms, estimate "
        f"{row['estimate_ms']:.2f} ms"
    )
    lines.append(
        f"    min lambda2 true {row['min_lambda2_true']:.4f}, est "
        f"{row['min_lambda2_est']:.4f}; min distance from step 1: true "
        f"{row['min_dist_true']:.2f} m, est {row['min_dist_est']:.2f} m (step 1: "
        f"{row['min_dist_true_step1']:.2f}); target sq. error: prior "
        f"{row['prior_sq_err_targets']:.0f}, max after step 10 "
        f"{row['max_sq_err_targets_after_10']:.2f}, final "
        f"{row['final_sq_err_targets']:.3f} (robots {row['final_sq_err_robots']:.3f}) m^2; "
        f"QP relaxed {row['relaxed']}, fallbacks {row['fallbacks']}"
    )
    return "\n".join(lines)


def _nees_line(row: dict) -> str:
    return (
        f"estimator {row['estimator']:9s} over {row['runs']} runs (steps >= 5): mean NEES "
        f"per dimension robots {row['mean_nees_robots']:.2f}, targets "
        f"{row['mean_nees_targets']:.2f}; mean squared error robots "
        f"{row['mean_sq_err_robots']:.3f}, targets {row['mean_sq_err_targets']:.3f} m^2 "
        f"({row['wall_s']:.0f} s)"
    )


def _quadrotor_line(row: dict) -> str:
    return (
        f"quadrotor {row['scenario']:11s} {row['integrator']:4s} "
        f"{row['workers']} process(es) {row['simulated_s']:.0f} "
        f"s simulated in {row['wall_s']:.1f} s: {row['real_time_factor']:.2f} simulated "
        f"s per wall s (physics {row['physics_hz']} Hz)"
    )


def _quadrotor_fidelity_line(row: dict) -> str:
    lines: list[str] = []
    parts = [
        f"{i}: min true distance {v['min_dist_true']:.3f} m, min true lambda2 "
        f"{v['min_lambda2_true']:.4f}, final sq. error targets "
        f"{v['final_sq_err_targets']:.3f} robots {v['final_sq_err_robots']:.3f} m^2, "
        f"tracking error max {v['tracking_error_max_m']:.3f} m"
        for i, v in ((k, row[k]) for k in ("rk4", "rk45"))
    ]
    lines.append(
        f"quadrotor rk4 vs rk45 on {row['scenario']}, {row['steps']} steps: the same "
        f"inputs flown open loop (no motor noise) differ by at most "
        f"{1e3 * row['max_position_difference_m']:.3f} mm; in closed loop "
        f"{1e3 * row['closed_loop_max_position_difference_m']:.1f} mm (same inputs: "
        f"{row['closed_loop_same_inputs']})"
    )
    lines.extend(f"    {part}" for part in parts)
    return "\n".join(lines)


def _safety_line(row: dict) -> str:
    lines: list[str] = []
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
    lines.append(f"    min true distance from step 1: {row['min_true_distance']:.2f} m")
    return "\n".join(lines)


def _greedy_notes(rows: list[dict]) -> list[str]:
    lines = []
    for candidates in sorted({r["candidates"] for r in rows if r["section"] == "greedy"}):
        exponent = growth_exponent(rows, candidates)
        if np.isfinite(exponent):
            lines.append(f"greedy time ~ N^{exponent:.2f} for N >= 20 with {candidates} candidates")
    return lines


PAPER = ("paper-n4m5", "paper-n5m5", "paper-n6m5")

SECTIONS = (
    Section(
        "greedy",
        lambda quick: bench_greedy(
            sizes=(10,) if quick else (5, 10, 20, 50, 100, 200),
            headings=(8,) if quick else (8, 16),
            repeats=5 if quick else 30,
        ),
        each(_greedy_line),
        ("greedy",),
        about(bench_greedy),
        _greedy_notes,
    ),
    Section(
        "qp",
        lambda quick: bench_qp((5, 10) if quick else (5, 10, 20, 50), 10 if quick else 50),
        each(_qp_line),
        ("qp",),
        about(bench_qp),
    ),
    Section(
        "step",
        lambda quick: bench_step((5,) if quick else (5, 20, 100), 4 if quick else 8),
        each(_step_line),
        ("step",),
        about(bench_step),
    ),
    Section(
        "gap",
        lambda quick: [bench_greedy_gap(20 if quick else 200)],
        each(_greedy_gap_line),
        ("greedy_gap",),
        about(bench_greedy_gap),
    ),
    Section(
        "loop",
        lambda quick: bench_loop(PAPER[:1] if quick else PAPER),
        each(_loop_line),
        ("loop",),
        about(bench_loop),
    ),
    Section(
        "nees",
        lambda quick: bench_nees(2 if quick else 40, 10 if quick else 30),
        each(_nees_line),
        ("nees",),
        about(bench_nees),
    ),
    Section(
        "quadrotor",
        lambda quick: bench_quadrotor(2 if quick else 10, 2 if quick else 50),
        each({"quadrotor": _quadrotor_line, "quadrotor_fidelity": _quadrotor_fidelity_line}),
        ("quadrotor", "quadrotor_fidelity"),
        about(bench_quadrotor),
    ),
    Section(
        "loop-quadrotor",
        lambda quick: bench_loop(PAPER[:1] if quick else PAPER, "quadrotor", 12 if quick else None),
        each(_loop_line),
        ("loop",),
        about(bench_loop),
    ),
    Section(
        "safety",
        lambda quick: bench_safety(10 if quick else 200, 10 if quick else 30),
        each(_safety_line),
        ("safety",),
        about(bench_safety),
    ),
)
