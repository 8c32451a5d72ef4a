"""Random closed-loop episodes: how often the safety guarantee's assumptions hold, and how
often the estimated and the true team break the constraints it cannot cover."""

from __future__ import annotations

import numpy as np

from safetrack.config import Scenario, validate
from safetrack.geometry import algebraic_connectivity, pairwise_distances
from safetrack.safety.cbf import margins
from safetrack.sim.loop import RunResult, run_scenario


def random_episode(seed: int, steps: int, kappa: float) -> Scenario:
    """A random team (N = 3..6, connected and collision-free at the start) tracking M = 2..5
    targets that drive off in random directions, slower than the robots."""
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(3, 7)), int(rng.integers(2, 6))
    positions = [np.zeros(2)]
    while len(positions) < n:
        anchor = positions[int(rng.integers(len(positions)))]
        angle = rng.uniform(0, 2 * np.pi)
        candidate = anchor + rng.uniform(3.5, 7.0) * np.array([np.cos(angle), np.sin(angle)])
        if min(np.linalg.norm(candidate - p) for p in positions) >= 3.5:
            positions.append(candidate)
    heading = rng.uniform(0, 2 * np.pi, m)
    speed = rng.uniform(0.1, 0.4, m)
    data = {
        "name": f"episode-{seed}",
        "seed": seed,
        "steps": steps,
        "robots": {"initial": np.array(positions).tolist(), "initial_cov": 25.0},
        "targets": {
            "initial": rng.uniform(-3, 3, (m, 2)).tolist(),
            "motion": {
                "kind": "constant_velocity",
                "velocities": (
                    speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], -1)
                ).tolist(),
            },
        },
        "safety": {"margin_sigmas": kappa},
    }
    return validate(Scenario, data, f"episode {seed}")


def episode_violations(result: RunResult) -> dict:
    """Per step t >= 1: did the current estimate satisfy the filter's constraints, did the
    planned configuration then satisfy them too (a violation there would break the
    guarantee), and did the posterior estimate and the truth keep min distance >= d_min
    (and >= d_min - 0.5) and lambda_2 > 0 on the nominal graph?"""
    cfg = result.scenario.safety
    keys = (
        "steps",
        "safe_now",
        "covered_violations",
        "nan",
        "est_closer",
        "true_closer",
        "est_closer_by_0.5",
        "true_closer_by_0.5",
        "est_disconnected",
        "true_disconnected",
    )
    counts = dict.fromkeys(keys, 0)
    for t in range(1, len(result.metrics)):
        (positions, cov), u = result.planned_on(t), result.u[t - 1]
        m = margins(cov, cfg.margin_sigmas, cfg.margin_cap)
        counts["steps"] += 1
        if not np.all(np.isfinite(result.est_robots[t])):
            counts["nan"] += 1
        if _satisfied(positions, m, cfg):
            counts["safe_now"] += 1
            counts["covered_violations"] += not _satisfied(positions + u, m, cfg, tol=1e-6)
        row = result.metrics[t]
        for kind in ("est", "true"):
            counts[f"{kind}_closer"] += row[f"min_dist_{kind}"] < cfg.d_min
            counts[f"{kind}_closer_by_0.5"] += row[f"min_dist_{kind}"] < cfg.d_min - 0.5
            counts[f"{kind}_disconnected"] += row[f"lambda2_{kind}"] <= 0
    return counts


def _satisfied(positions, m, cfg, tol: float = 0.0) -> bool:
    n = positions.shape[0]
    iu = np.triu_indices(n, 1)
    clear = np.all(pairwise_distances(positions)[iu] >= cfg.d_min + m[iu] - tol)
    return bool(clear and algebraic_connectivity(positions, cfg.comm_range, m) >= cfg.eps - tol)


def safety_statistics(
    episodes: int, steps: int, kappa: float, first_seed: int = 0, sense_before_moving: bool = True
) -> dict:
    """Totals over ``episodes`` random episodes, plus the min true distance from step 1
    (``sense_before_moving`` False plans the first step on the bare prior, for the
    before/after comparison)."""
    totals: dict = {}
    worst_true_distance = np.inf
    for seed in range(first_seed, first_seed + episodes):
        scenario = random_episode(seed, steps, kappa)
        scenario = scenario.model_copy(update={"sense_before_moving": sense_before_moving})
        result = run_scenario(scenario)
        for key, value in episode_violations(result).items():
            totals[key] = totals.get(key, 0) + value
        worst_true_distance = min(
            worst_true_distance, *(row["min_dist_true"] for row in result.metrics[1:])
        )
        del result
    totals.update(
        episodes=episodes,
        kappa=kappa,
        sense_before_moving=sense_before_moving,
        min_true_distance=worst_true_distance,
    )
    return totals
