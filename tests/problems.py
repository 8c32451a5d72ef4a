"""Shared tiny problems for the tests: seeded random beliefs and planning problems."""

from __future__ import annotations

import numpy as np

from safetrack.config import CandidatesConfig, ModelConfig, PlannerConfig
from safetrack.estimation.belief import Belief
from safetrack.models import SystemModel
from safetrack.planning import PlanningProblem
from safetrack.planning.candidates import candidate_inputs

# Model variants that exercise every branch of the objective and the filters.
MODEL_VARIANTS = {
    "default": ModelConfig(),
    "constant_velocity": ModelConfig(target_model="constant_velocity"),
    "range_bearing_between_robots": ModelConfig(robot_sensor="range_bearing"),
    "bearing_only_targets": ModelConfig(target_sensor="bearing_only"),
    "sensing_range_and_no_gps": ModelConfig(sensing_range=6.0, gps_denied=[0]),
    "position_independent_robot_block": ModelConfig(relative={"std0": 0.5, "alpha": 0.0}),
    "gps_std_2": ModelConfig(gps_std=2.0),  # R = 4 I: a GPS variance that is not 1
}


RANGE_LIMITED = {
    name: variant.model_copy(update={"sensing_range": 4.0})
    for name, variant in MODEL_VARIANTS.items()
}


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
    isotropic: bool = False,
    include_zero: bool = True,
    weights: tuple[float, float] = (1.0, 1.0),
) -> PlanningProblem:
    model = model or ModelConfig()
    d = 4 if model.target_model == "constant_velocity" else 2
    planner = PlannerConfig(
        kind=kind,
        candidates=CandidatesConfig(
            magnitude=magnitude, headings=headings, include_zero=include_zero
        ),
        weights={"robots": weights[0], "targets": weights[1]},
    )
    belief = random_belief(rng, n, m, d)
    if isotropic:  # P_R = A (x) I2: the planner's N x N reduction of the robot block applies
        belief = Belief(
            belief.robot_mean,
            np.kron(random_spd(rng, n), np.eye(2)),
            belief.target_mean,
            belief.target_cov,
        )
    return PlanningProblem(
        belief=belief,
        model=SystemModel.from_config(model),
        planner=planner,
        candidates=candidate_inputs(planner.candidates),
    )


def spread(problem, rng, size):
    """The problem with its robots and targets uniform over a size x size square."""
    b = problem.belief
    target_mean = b.target_mean.copy()
    target_mean[:, :2] = rng.uniform(0, size, (b.n_targets, 2))
    belief = type(b)(rng.uniform(0, size, (b.n_robots, 2)), b.robot_cov, target_mean, b.target_cov)
    return PlanningProblem(belief, problem.model, problem.planner, problem.candidates)


def n20(steps, **team):
    """The built-in team-n20m20-range for ``steps`` steps with these `team:` settings."""
    from safetrack.config import Scenario, load_scenario

    data = load_scenario("team-n20m20-range", steps=steps).model_dump(mode="json")
    data["team"].update(team)
    return Scenario.model_validate(data)
