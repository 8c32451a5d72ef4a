"""The paper's Random baseline: each robot picks a candidate uniformly."""

from __future__ import annotations

import numpy as np

from safetrack.planning.base import Planner, PlanningProblem, PlanResult, result_at


class RandomPlanner(Planner):
    """Each robot draws one candidate index uniformly from the given Generator."""

    name = "random"

    def choose(self, problem: PlanningProblem, rng: np.random.Generator) -> PlanResult:
        indices = rng.integers(problem.candidates.shape[0], size=problem.belief.n_robots)
        controls = problem.candidates[indices]
        return result_at(self.name, problem.objective(), controls, problem.belief.robot_mean, 0)
