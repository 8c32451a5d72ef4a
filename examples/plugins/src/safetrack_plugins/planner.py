"""A planner plugin: the contract is a :class:`safetrack.planning.Planner` subclass,
constructed as ``Planner(config)`` (the scenario's ``planner:`` block), whose
``choose(problem, rng)`` returns a :class:`safetrack.planning.PlanResult` with one input
per robot, ``controls`` (N, 2) floats in m per step."""

from __future__ import annotations

import numpy as np

from safetrack.planning import Planner, PlanningProblem, PlanResult
from safetrack.planning.base import result_at


class NearestTargetPlanner(Planner):
    """Pursuit: each robot heads for the target whose estimated position is nearest its
    own estimate. Of the candidate inputs (``problem.candidates``, the same set for every
    robot) it takes the one that leaves its estimated position closest to that target's;
    on a tie, the first such target and the first such candidate. It ignores the
    information objective (the result reports f at its choice) and draws nothing from
    ``rng``."""

    name = "nearest-target"

    def choose(self, problem: PlanningProblem, rng: np.random.Generator) -> PlanResult:
        robots = problem.belief.robot_mean  # (N, 2)
        targets = problem.belief.target_positions  # (M, 2)
        gaps = np.linalg.norm(robots[:, None] - targets[None], axis=-1)  # (N, M)
        goals = targets[np.argmin(gaps, axis=1)]  # (N, 2)
        reached = robots[:, None] + problem.candidates[None]  # (N, C, 2)
        choice = np.argmin(np.linalg.norm(reached - goals[:, None], axis=-1), axis=1)
        controls = problem.candidates[choice]
        return result_at(self.name, problem.objective(), controls, robots, evaluations=0)
