"""The true optimum over the joint discrete input set, to measure greedy's gap."""

from __future__ import annotations

import numpy as np

from safetrack.errors import PlanningError
from safetrack.planning.base import Planner, PlanningProblem, PlanResult

# Joint configurations evaluated per batched call (bounds memory at ~ CHUNK * N^2 floats).
_CHUNK = 4096


class ExhaustivePlanner(Planner):
    """Evaluates f at all |U|^N joint inputs, in the order of ``itertools.product``
    (robot 0's index varies slowest), and keeps the first strict minimum. Refuses when
    |U|^N exceeds ``planner.max_evaluations``."""

    name = "exhaustive"

    def choose(self, problem: PlanningProblem, rng: np.random.Generator) -> PlanResult:
        U, xhat = problem.candidates, problem.belief.robot_mean
        n, c = xhat.shape[0], U.shape[0]
        total = c**n
        if total > self.config.max_evaluations:
            raise PlanningError(
                f"planner.max_evaluations: exhaustive search over {c}^{n} = {total} joint "
                f"inputs exceeds the limit of {self.config.max_evaluations}"
            )
        objective = problem.objective()
        best_value, best_index, best_values, best_row = np.inf, -1, None, 0
        # Chunks in enumeration order, strict improvement only: the first minimum wins.
        for start in range(0, total, _CHUNK):
            flat = np.arange(start, min(start + _CHUNK, total))
            indices = np.stack(np.unravel_index(flat, (c,) * n), axis=-1)  # (chunk, N)
            values = objective.evaluate(xhat + U[indices])
            row = int(np.argmin(values.total))
            if values.total[row] < best_value:
                best_value, best_index, best_values, best_row = (
                    values.total[row],
                    start + row,
                    values,
                    row,
                )
        if best_values is None:  # every value NaN: no combination compares as best
            raise PlanningError("exhaustive: no combination of candidates has a finite f")
        chosen = np.unravel_index(best_index, (c,) * n)
        return PlanResult(
            planner=self.name,
            controls=U[list(chosen)],
            objective=float(best_values.total[best_row]),
            trace_robots=float(best_values.trace_robots[best_row]),
            trace_targets=float(best_values.trace_targets[best_row]),
            evaluations=total,
            time_ms=0.0,
        )
