"""Scale sections of `safetrack bench` (reference 7.4): greedy with a finite sensing range,
and team mode's consensus and colour-parallel planning against flood as the team grows."""

from __future__ import annotations

import numpy as np

from safetrack.config import CandidatesConfig, ModelConfig, PlannerConfig
from safetrack.estimation.belief import Belief
from safetrack.models import SystemModel
from safetrack.planning import PlanningProblem
from safetrack.planning.candidates import candidate_inputs

# team-n20m20-range's density: 20 robots and 20 targets on 60 m x 60 m.
AREA_PER_ROBOT = 60.0 * 60.0 / 20


def range_problem(n: int, sensing_range: float = 12.0, seed: int = 0) -> PlanningProblem:
    """n robots and n targets uniform over the square that keeps team-n20m20-range's
    density, P_R = I, P_T = 10 I, candidates 1.5 m, sensing range 12 m."""
    rng = np.random.default_rng(seed)
    side = float(np.sqrt(AREA_PER_ROBOT * n))
    planner = PlannerConfig(candidates=CandidatesConfig(magnitude=1.5))
    belief = Belief(
        robot_mean=rng.uniform(0, side, (n, 2)),
        robot_cov=np.eye(2 * n),
        target_mean=rng.uniform(0, side, (n, 2)),
        target_cov=np.tile(10 * np.eye(2), (n, 1, 1)),
    )
    model = SystemModel.from_config(ModelConfig(sensing_range=sensing_range))
    return PlanningProblem(belief, model, planner, candidate_inputs(planner.candidates))


def bench_greedy_range(sizes=(25, 50, 100, 200, 400), whole_up_to: int = 200, repeats=10):
    """Greedy at N = M robots and targets, sensing range 12 m, fixed density: the rounds
    that compute only what a robot's candidates can change against whole rounds (the
    compiled kernels), in the same run; the two must choose the same."""
    from safetrack.experiments.bench import timed
    from safetrack.planning.greedy import GreedyPlanner

    rows = []
    for n in sizes:
        problem = range_problem(n)
        local = GreedyPlanner(problem.planner, local=True)
        chosen, _ = local.rounds(problem)
        row = {
            "section": "greedy_range",
            "N": n,
            "local": timed(lambda p=problem, g=local: g.rounds(p), repeats, 20.0),
        }
        if n <= whole_up_to:
            whole = GreedyPlanner(problem.planner, local=False)
            same, _ = whole.rounds(problem)
            row["whole"] = timed(lambda p=problem, g=whole: g.rounds(p), repeats, 30.0)
            row["same_choices"] = bool(np.array_equal(chosen, same))
            row["speedup"] = row["whole"]["median_ms"] / row["local"]["median_ms"]
        rows.append(row)
    return rows


def range_exponent(rows: list[dict], key: str) -> float:
    """The slope of log(median time) against log(N) over the rows that have ``key``."""
    points = [(r["N"], r[key]["median_ms"]) for r in rows if key in r]
    if len(points) < 2:
        return float("nan")
    n, t = np.log(np.array(points)).T
    return float(np.polyfit(n, t, 1)[0])


def format_scale_rows(rows: list[dict]) -> list[str]:
    lines = []
    greedy = [r for r in rows if r["section"] == "greedy_range"]
    for row in greedy:
        local = row["local"]
        line = (
            f"greedy range 12 m N=M={row['N']:<4} local rounds {local['median_ms']:9.2f} ms "
            f"[{local['q25_ms']:.2f}-{local['q75_ms']:.2f}]"
        )
        if "whole" in row:
            line += (
                f"  whole rounds {row['whole']['median_ms']:9.2f} ms  speedup "
                f"{row['speedup']:6.1f}x  same choices: {row['same_choices']}"
            )
        lines.append(line)
    if greedy:
        lines.append(
            f"greedy range 12 m: local ~ N^{range_exponent(greedy, 'local'):.2f}, whole ~ "
            f"N^{range_exponent(greedy, 'whole'):.2f}"
        )
    return lines


def scale_scenario(n: int, steps: int, estimation: str, planning: str = "parallel", rounds=3):
    """team-n20m20-range grown to n robots at its density: the robots on a grid 9 m apart,
    n targets, one near each robot's slot."""
    from safetrack.config import LayoutConfig, Scenario, layout_positions, load_scenario

    data = load_scenario("team-n20m20-range", steps=steps).model_dump(mode="json")
    grid = {"layout": "grid", "count": n, "spacing": 9.0, "center": [0.0, 0.0]}
    slots = layout_positions(LayoutConfig(**grid))
    rng = np.random.default_rng(n)
    data["name"] = f"team-n{n}m{n}-range"
    data["robots"]["initial"] = grid
    # One target within 6 m (per axis) of every robot's slot: each is seen from the start.
    data["targets"]["initial"] = (slots + rng.uniform(-6.0, 6.0, slots.shape)).tolist()
    data["team"].update(estimation=estimation, planning=planning, consensus_rounds=rounds)
    return Scenario.model_validate(data)


def _run_row(section: str, result, extra: dict) -> dict:
    """Medians over steps 2.. of a team run: per-robot compute (the slowest robot's plan,
    safety filter and estimate), radio traffic per robot, sub-rounds; safety on the truth
    from step 1; mean NEES and errors from step 5."""
    metrics, network = result.metrics[2:], result.network[2:]
    n = result.true_robots.shape[1]
    live = np.array([r["live_robots"] for r in network])
    median = lambda rows, key: float(np.median([r[key] for r in rows]))  # noqa: E731
    compute = [r["plan_ms"] + r["safety_ms"] + r["estimate_ms"] for r in metrics]
    late = result.metrics[5:]
    return {
        "section": section,
        "N": n,
        **extra,
        "steps": result.scenario.steps,
        "compute_ms": float(np.median(compute)),
        "plan_ms": median(metrics, "plan_ms"),
        "safety_ms": median(metrics, "safety_ms"),
        "estimate_ms": median(metrics, "estimate_ms"),
        "step_wall_ms": median(network, "step_wall_ms"),
        "messages_per_robot": float(np.median([r["messages_sent"] for r in network] / live)),
        "bytes_per_robot": float(np.median([r["bytes_delivered"] for r in network] / live)),
        "sub_rounds": median(network, "sub_rounds"),
        "plan_sub_rounds": median(network, "plan_sub_rounds"),
        "colours": median(network, "colours"),
        "min_lambda2_true": min(m["lambda2_true"] for m in result.metrics[1:]),
        "min_dist_true": min(m["min_dist_true"] for m in result.metrics[1:]),
        "nees_robots": float(np.mean([m["nees_robots"] for m in late])),
        "nees_targets": float(np.mean([m["nees_targets"] for m in late])),
        "sq_err_robots": float(np.mean([m["sq_err_robots"] for m in late])),
        "sq_err_targets": float(np.mean([m["sq_err_targets"] for m in late])),
        "trace_robots": float(np.mean([m["trace_robots"] for m in late])),
        "trace_targets": float(np.mean([m["trace_targets"] for m in late])),
    }


def bench_team_scale(sizes=(10, 20, 50, 100), steps: int = 20, flood_up_to: int = 100):
    """Per team size (memory transport, parallel planning): consensus (L = 3) and flood
    side by side; per-robot compute, messages and bytes per robot per step, sub-rounds."""
    from safetrack.team.launch import run_team

    rows = []
    for n in sizes:
        for estimation in ("consensus", "flood"):
            if estimation == "flood" and n > flood_up_to:
                continue
            result = run_team(scale_scenario(n, steps, estimation))
            rows.append(_run_row("team_scale", result, {"estimation": estimation}))
    return rows
