"""Scale sections of `safetrack bench` (reference 7.4): greedy with a finite sensing range,
and team mode's consensus and colour-parallel planning against flood as the team grows."""

from __future__ import annotations

import numpy as np

from safetrack.config import CandidatesConfig, ModelConfig, PlannerConfig
from safetrack.estimation.belief import Belief
from safetrack.experiments.accuracy import accuracy, late_rows, late_steps, with_team
from safetrack.experiments.bench_core import Section, about, each, timed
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


def _greedy_range_line(row: dict) -> str:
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
    return line


def _greedy_range_notes(rows: list[dict]) -> list[str]:
    greedy = [r for r in rows if r["section"] == "greedy_range"]
    if not greedy:
        return []
    return [
        f"greedy range 12 m: local ~ N^{range_exponent(greedy, 'local'):.2f}, whole ~ "
        f"N^{range_exponent(greedy, 'whole'):.2f}"
    ]


def _team_scale_line(row: dict) -> str:
    held = "whole team" if row["horizon"] is None else f"horizon {row['horizon']:g} m"
    return (
        f"team scale N={row['N']:<4} {row['estimation']:9s} ({held:14s}): per-robot "
        f"compute {row['compute_ms']:6.1f} ms slowest, {row['compute_median_ms']:.1f} "
        f"ms median (slowest plan {row['plan_ms']:.1f}, safety "
        f"{row['safety_ms']:.1f}, estimate {row['estimate_ms']:.1f}), step wall "
        f"{row['step_wall_ms']:.0f} ms; per robot per "
        f"step {row['messages_per_robot']:.1f} messages, {row['bytes_per_robot'] / 1e3:.1f}"
        f" kB delivered, sent {row['sent_per_robot'] / 1e3:.1f} kB (most "
        f"{row['sent_max'] / 1e3:.1f} kB); sub-rounds {row['sub_rounds']:.0f} "
        f"(planning {row['plan_sub_rounds']:.0f},"
        f" {row['colours']:.0f} colours); true min lambda2 {row['min_lambda2_true']:.2e},"
        f" min distance {row['min_dist_true']:.2f} m; NEES robots "
        f"{row['nees_robots']:.2f} targets {row['nees_targets']:.2f}; sq. error robots "
        f"{row['sq_err_robots']:.2f} targets {row['sq_err_targets']:.2f} m^2"
    )


def _parallel_agreement_line(row: dict) -> str:
    return (
        f"parallel vs Algorithm 1 in colour order N={row['N']:<4}: "
        f"{row['robots_differ']} of {row['robots']} robots choose differently over "
        f"{row['problems']} problems, f gap max {row['max_f_gap']:.2e}; median "
        f"{row['colours_median']:.0f} colours"
    )


def _team_consensus_line(row: dict) -> str:
    return (
        f"consensus {row['scenario']:17s} {row['variant']:21s} L={row['rounds']:<2}: "
        f"NEES robots "
        f"{row['nees_robots']:.2f} targets {row['nees_targets']:.2f} (centralized "
        f"{row['central_nees_robots']:.2f} / {row['central_nees_targets']:.2f}); "
        f"against centralized: sq. error robots {row['sq_err_robots_ratio']:.2f}x "
        f"targets {row['sq_err_targets_ratio']:.2f}x, trace robots "
        f"{row['trace_robots_ratio']:.2f}x targets {row['trace_targets_ratio']:.2f}x "
        f"(reach bound {row['reach_sq_err_robots_ratio']:.2f}x "
        f"{row['reach_sq_err_targets_ratio']:.2f}x, "
        f"{row['reach_trace_robots_ratio']:.2f}x {row['reach_trace_targets_ratio']:.2f}x); "
        + (
            ""
            if row["sq_err_near"] is None
            else f"targets in sensing range sq. error {row['sq_err_near']:.3f} "
            f"(centralized {row['central_sq_err_near']:.3f}) m^2 each; "
        )
        + f"estimate {row['estimate_ms']:.1f} ms; "
        f"per robot per step {row['messages_per_robot']:.1f} messages, "
        f"{row['bytes_per_robot'] / 1e3:.1f} kB (flood "
        f"{row['flood_messages_per_robot']:.1f}, {row['flood_bytes_per_robot'] / 1e3:.1f}"
        f" kB); true min lambda2 "
        f"{row['min_lambda2_true']:.2e}, min distance {row['min_dist_true']:.2f} m"
    )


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
    """Medians over steps 2.. of a team run: per-robot compute (the slowest and the median
    robot's own plan + safety filter + estimate; the parts: the slowest robot's each),
    radio traffic per robot, sub-rounds; safety on the truth
    from step 1; mean NEES and errors from step 5."""
    metrics, network = result.metrics[2:], result.network[2:]
    n = result.true_robots.shape[1]
    live = np.array([r["live_robots"] for r in network])
    median = lambda rows, key: float(np.median([r[key] for r in rows]))  # noqa: E731
    late = late_rows(result.metrics)
    return {
        "section": section,
        "N": n,
        **extra,
        "steps": result.scenario.steps,
        "compute_ms": median(network, "compute_ms_max"),  # the slowest robot's own
        "compute_median_ms": median(network, "compute_ms_median"),  # the median robot's
        "plan_ms": median(metrics, "plan_ms"),
        "safety_ms": median(metrics, "safety_ms"),
        "estimate_ms": median(metrics, "estimate_ms"),
        "step_wall_ms": median(network, "step_wall_ms"),
        "messages_per_robot": float(np.median([r["messages_sent"] for r in network] / live)),
        "bytes_per_robot": float(np.median([r["bytes_delivered"] for r in network] / live)),
        "sent_per_robot": float(np.median([r["bytes_sent"] for r in network] / live)),
        "sent_max": median(network, "bytes_sent_max"),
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


def bench_team_scale(
    sizes=(10, 20, 50, 100), steps: int = 20, horizon: float = 30.0, whole_up_to: int = 50
) -> list[dict]:
    """Per team size at team-n20m20-range's density (memory transport, parallel planning):
    consensus (L = 3) with beliefs held within ``horizon`` m, and up to ``whole_up_to``
    robots consensus over the whole team and flood; per-robot compute, messages and bytes
    per robot per step, sub-rounds, safety on the truth, consistency and errors."""
    from safetrack.team.launch import run_team

    rows = []
    for n in sizes:
        runs = [("consensus", horizon)]
        if n <= whole_up_to:
            runs += [("consensus", None), ("flood", None)]
        for estimation, held in runs:
            scenario = scale_scenario(n, steps, estimation)
            scenario = scenario.model_copy(
                update={"team": scenario.team.model_copy(update={"horizon": held})}
            )
            result = run_team(scenario)
            rows.append(_run_row("team_scale", result, {"estimation": estimation, "horizon": held}))
    return rows


def bench_parallel_agreement(sizes=(10, 20, 50, 100), problems: int = 10) -> list[dict]:
    """Colour-parallel greedy (its reference, :func:`colour_parallel`) against Algorithm 1
    in the colour order on random problems at the scale density, with both weights: how
    many robots choose differently (the robot term couples all robots), the relative gap
    in f, and the colours against N."""
    from safetrack.planning.greedy import GreedyPlanner, colour_order, colour_parallel

    rows = []
    for n in sizes:
        differ, gaps, colours = 0, [], []
        for seed in range(problems):
            problem = range_problem(n, seed=seed)
            planner = GreedyPlanner(problem.planner)
            chosen, colour = colour_parallel(planner, problem)
            expected, values = planner.rounds(problem, order=colour_order(colour))
            differ += int(np.sum(chosen != expected))
            q = problem.belief.robot_mean + problem.candidates[chosen]
            f = problem.objective().evaluate(q[None]).total[0]
            gaps.append(f / values.total[0] - 1.0)
            colours.append(int(colour.max()) + 1)
        rows.append(
            {
                "section": "parallel_agreement",
                "N": n,
                "problems": problems,
                "robots_differ": differ,
                "robots": n * problems,
                "max_f_gap": float(np.max(np.abs(gaps))),
                "mean_f_gap": float(np.mean(gaps)),
                "colours_median": float(np.median(colours)),
            }
        )
    return rows


# team-consensus's variants: (label, what they set in model, what they set in team)
_OBSERVER = {"observer_uncertainty": True}
_BOUNDED = {**_OBSERVER, "observer_correlation": "bounded"}
CONSENSUS_VARIANTS = (
    ("paper filter", {"observer_uncertainty": False}, {}),
    ("+observer noise", _OBSERVER, {}),
    ("+obs., bounded", _BOUNDED, {}),
    ("+obs., bounded, lag 1", _BOUNDED, {"consensus_lag": 1}),
    ("+obs., bounded, lag 2", _BOUNDED, {"consensus_lag": 2}),
    ("+obs., 2nd pass", _OBSERVER, {"consensus_target_pass": True}),
    ("+obs., det. CI", _OBSERVER, {"consensus_priors": "determinant"}),
    ("+obs., averaged", _OBSERVER, {"consensus_novel": "average"}),
)


CONSENSUS_SCENARIOS = ("team-n20m20-range", "paper-n4m5", "paper-n5m5", "paper-n6m5")
# `--quick`: one variant of each kind of filter and of each consensus option's path.
QUICK_VARIANTS = tuple(
    v
    for v in CONSENSUS_VARIANTS
    if v[0] in ("paper filter", "+obs., bounded, lag 1", "+obs., 2nd pass", "+obs., averaged")
)


def bench_team_consensus(
    rounds=(1, 3, 10),
    steps: int | None = None,
    scenarios=CONSENSUS_SCENARIOS,
    variants=CONSENSUS_VARIANTS,
) -> list[dict]:
    """Consensus on information against the centralized run and flood, on
    team-n20m20-range (whole-team beliefs) and the paper settings (sensing range unlimited:
    sequential planning), for L rounds, in the variants of ``CONSENSUS_VARIANTS``: the
    paper's target update; ``model.observer_uncertainty`` (both sides the same filter);
    that bounded for correlated robot errors (``model.observer_correlation: bounded``),
    also with the last 1 and 2 steps filtered again (``team.consensus_lag``);
    ``model.observer_uncertainty`` with ``team.consensus_target_pass``, with the prior
    weights of optimal covariance intersection (``team.consensus_priors: determinant``),
    and with the novel pairs averaged instead of packed (``team.consensus_novel:
    average``). Each row: mean NEES per dimension from step 5, squared errors and traces
    as ratios to the centralized run's, and (with a sensing range) the squared error of
    the targets within it of each robot, which its plan acts on; messages and bytes per
    robot per step against flood; and the reach bound of the run
    (:mod:`safetrack.experiments.reach`): the same ratios for the centralized filter on
    only the readings that L rounds a step can bring each robot, on that run's
    trajectory, against the filter on every reading there: what no scheme of L rounds a
    step can beat without relaying."""
    from safetrack.config import load_scenario
    from safetrack.experiments.reach import reach_bound
    from safetrack.sim.loop import run_scenario
    from safetrack.team.launch import run_team

    rows = []
    for name in scenarios:
        references: dict[tuple, tuple] = {}
        for label, filter_, variant in variants:
            scenario = load_scenario(name, steps=steps)
            model = scenario.model.model_copy(update=filter_)
            key = tuple(sorted(filter_.items()))
            # The choices are exchanged (parallel; sequential without a sensing range), so
            # that robots whose beliefs differ still plan one joint input.
            base = with_team(scenario.model_copy(update={"model": model}), planning="parallel")
            if key not in references:  # the target pass changes neither of these
                flood = run_team(with_team(base, estimation="flood"))
                reference = run_scenario(base)
                references[key] = (
                    {**accuracy(reference), "sq_err_near": _near_error(reference)},
                    _run_row("team_consensus", flood, {}),
                )
            central, flood = references[key]
            for L in rounds:
                team = {"estimation": "consensus", "consensus_rounds": L, **variant}
                result = run_team(with_team(base, **team))
                extra = {"scenario": name, "rounds": L, "variant": label}
                row = _run_row("team_consensus", result, extra)
                for key in ("sq_err_robots", "sq_err_targets", "trace_robots", "trace_targets"):
                    row[key + "_ratio"] = row[key] / central[key]
                for key in ("nees_robots", "nees_targets", "sq_err_near"):
                    row["central_" + key] = central[key]
                row["sq_err_near"] = _near_error(result)
                bound = reach_bound(result, L, late_steps(len(result.metrics)))
                for key in ("sq_err_robots", "sq_err_targets", "trace_robots", "trace_targets"):
                    row["reach_" + key + "_ratio"] = bound[key + "_ratio"]
                row["flood_bytes_per_robot"] = flood["bytes_per_robot"]
                row["flood_messages_per_robot"] = flood["messages_per_robot"]
                rows.append(row)
    return rows


def _near_error(result) -> float | None:
    """The mean squared error (m^2 per target) of every robot's estimate of the targets
    within the sensing range of its true position, from step 5 (None without a sensing
    range): the targets its own plan acts on. A team run's are each robot's own beliefs;
    a centralized run's, the one shared belief."""
    sensing = result.scenario.model.sensing_range
    if sensing is None:
        return None
    late = late_steps(len(result.metrics))
    robots, targets = result.true_robots[late], result.true_targets[late]
    arrays = result.team.arrays or {}
    if "beliefs_targets" in arrays:
        estimates = arrays["beliefs_targets"][late][..., :2]  # (T, N, M, 2)
    else:
        estimates = np.broadcast_to(
            result.est_targets[late][:, None, :, :2], (*robots.shape[:2], *targets.shape[1:])
        )
    near = np.linalg.norm(robots[:, :, None] - targets[:, None], axis=-1) <= sensing
    errors = np.sum((estimates - targets[:, None]) ** 2, axis=-1)
    return float(np.mean(errors[near & np.isfinite(errors)]))


SECTIONS = (
    Section(
        "greedy-range",
        lambda quick: bench_greedy_range(
            (25, 50) if quick else (25, 50, 100, 200, 400), repeats=3 if quick else 10
        ),
        each(_greedy_range_line),
        ("greedy_range",),
        about(bench_greedy_range),
        _greedy_range_notes,
    ),
    Section(
        "team-scale",
        lambda quick: (
            bench_team_scale((10,) if quick else (10, 20, 50, 100), 4 if quick else 20)
            + bench_parallel_agreement((10,) if quick else (10, 20, 50, 100), 2 if quick else 10)
        ),
        each({"team_scale": _team_scale_line, "parallel_agreement": _parallel_agreement_line}),
        ("team_scale", "parallel_agreement"),
        about(bench_team_scale) + " " + about(bench_parallel_agreement),
    ),
    Section(
        "team-consensus",
        lambda quick: bench_team_consensus(
            (1,) if quick else (1, 3, 10),
            6 if quick else None,
            ("team-n20m20-range", "paper-n4m5") if quick else CONSENSUS_SCENARIOS,
            QUICK_VARIANTS if quick else CONSENSUS_VARIANTS,
        ),
        each(_team_consensus_line),
        ("team_consensus",),
        about(bench_team_consensus),
    ),
)
