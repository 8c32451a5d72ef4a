"""Shared tiny problems for the tests: seeded random beliefs and planning problems."""

from __future__ import annotations

import numpy as np

from safetrack.config import CandidatesConfig, ModelConfig, PlannerConfig
from safetrack.estimation.belief import Belief
from safetrack.models import SystemModel
from safetrack.planning import PlanningProblem
from safetrack.planning.candidates import candidate_inputs


def random_spd(rng: np.random.Generator, n: int, scale: float = 1.0) -> np.ndarray:
    A = rng.standard_normal((n, n))
    return scale * (np.eye(n) + 0.3 * A @ A.T / n)


def random_belief(
    rng: np.random.Generator, n: int, m: int, d: int = 2, size: float = 10.0
) -> Belief:
    """Robots and targets uniform in a size x size square, random SPD covariances."""
    target_mean = rng.uniform(0, size, (m, d))
    if d == 4:
        target_mean[:, 2:] = rng.normal(0, 0.3, (m, 2))
    return Belief(
        robot_mean=rng.uniform(0, size, (n, 2)),
        robot_cov=random_spd(rng, 2 * n),
        target_mean=target_mean,
        target_cov=np.array([random_spd(rng, d, 10.0) for _ in range(m)]).reshape(m, d, d),
    )


def random_problem(
    rng: np.random.Generator,
    n: int,
    m: int,
    kind: str = "greedy",
    magnitude: float = 1.5,
    headings: int = 8,
    model: ModelConfig | None = None,
) -> PlanningProblem:
    model = model or ModelConfig()
    d = 4 if model.target_model == "constant_velocity" else 2
    planner = PlannerConfig(
        kind=kind, candidates=CandidatesConfig(magnitude=magnitude, headings=headings)
    )
    return PlanningProblem(
        belief=random_belief(rng, n, m, d),
        model=SystemModel.from_config(model),
        planner=planner,
        candidates=candidate_inputs(planner.candidates),
    )
