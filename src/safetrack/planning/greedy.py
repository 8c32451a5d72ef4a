"""The paper's Algorithm 1: greedy control input selection (reference 2.6)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from safetrack.planning import kernels
from safetrack.planning.base import Planner, PlanningProblem, PlanResult
from safetrack.planning.objective import ObjectiveValues
from safetrack.planning.reference import ekf_objective


class GreedyPlanner(Planner):
    """Robots choose in index order 0..N-1. While robot i chooses, robots < i sit at
    ``xhat + chosen input``, robot i at ``xhat + candidate`` and robots > i at ``xhat``
    (zero input); robot i keeps the first candidate with the strictly smallest f.

    The sensor models run batched in numpy: the targets' information from every candidate
    position of every robot once per decision, robot i's pair weights with the current
    configuration once per round. The targets' information matrices and the robot block
    Lambda_R of the current configuration are carried from round to round, and a round
    (robot i's candidates: Lambda_R with only robot i's pairs changed, the traces, the
    first strict minimum) is one call of :func:`kernels.greedy_round` (compiled or numpy).
    ``batched=False`` is the paper's way instead: every candidate's f computed one at a
    time by the EKF's Joseph-form covariance update (:mod:`safetrack.planning.reference`);
    the same decisions, kept as the benchmark's baseline.
    """

    name = "greedy"

    def __init__(self, config, batched: bool = True):
        super().__init__(config)
        self.batched = batched

    def choose(self, problem: PlanningProblem, rng: np.random.Generator) -> PlanResult:
        if not self.batched:
            xhat = problem.belief.robot_mean
            return self._choose_one_at_a_time(
                problem, problem.candidates, xhat, np.zeros_like(xhat)
            )
        chosen, values = self.rounds(problem)
        n, c = chosen.size, problem.candidates.shape[0]
        return _result(values, problem.candidates[chosen], n * c)

    def rounds(
        self,
        problem: PlanningProblem,
        fixed: Mapping[int, int] | None = None,
        last: int | None = None,
    ) -> tuple[np.ndarray, ObjectiveValues]:
        """Algorithm 1's rounds 0..``last`` (default: every robot): the candidate index each
        robot chose (int, (last + 1,)) and f's values at the configuration they reach.

        ``fixed`` maps a robot to a candidate index decided elsewhere (team mode's
        distributed greedy: the choices of earlier robots received over the radio); its
        round applies that candidate instead of searching. A round that applies the
        candidate the search would have chosen leaves the same state, bit for bit.
        """
        fixed = fixed or {}
        U = problem.candidates  # (C, 2)
        xhat = problem.belief.robot_mean  # (N, 2)
        n, c = xhat.shape[0], U.shape[0]
        last = n - 1 if last is None else last
        chosen = np.zeros(last + 1, dtype=int)
        objective = problem.objective()
        # Every position a robot can take this decision: its C candidates, then (index C)
        # where it stands until its round. The targets' information from each, computed once.
        positions = np.concatenate([xhat[:, None, :] + U, xhat[:, None, :]], axis=1)
        information = objective.target_pair_information(positions)  # (N, C+1, M, 2, 2)
        # The targets' information matrices at the current configuration q (M, 2, 2).
        posterior = objective.target_prior_information + information[:, c].sum(axis=0)
        q = xhat.copy()  # the configuration of the current round
        moving = objective.fixed_robot_trace is None  # does the robot block depend on q?
        if moving:
            Lambda = objective.robot_information(q[None])[0]  # (bN, bN) at q
            robot_scale = objective.robot_trace_scale
        else:  # placeholders the round does not read
            Lambda, W_i = np.zeros((0, 0)), np.zeros((c + 1, 0, 0, 0))
            robot_scale = objective.fixed_robot_trace
        for i in range(last + 1):
            # A fixed round offers the round only its one candidate (and where it stands).
            offered = np.array([fixed[i], c]) if i in fixed else slice(None)
            if moving:  # robot i's pair weights with every robot at q, at each position
                W_i = objective.weights_between(positions[i][offered][:, None, :], q[None])
            best, trace_robots, trace_targets = kernels.greedy_round(
                Lambda,
                posterior,
                i,
                W_i,
                information[i][offered],
                moving,
                robot_scale,
                objective.weight_robots,
                objective.weight_targets,
            )
            chosen[i] = fixed[i] if i in fixed else best
            q[i] = positions[i, chosen[i]]
        # The last round's winner is evaluated at the final configuration: its f is the answer.
        return chosen, objective.combine(np.array([trace_robots]), np.array([trace_targets]))

    @staticmethod
    def _choose_one_at_a_time(problem, U, xhat, chosen) -> PlanResult:
        q = xhat.copy()
        for i in range(xhat.shape[0]):
            best_value, best = np.inf, 0
            for k in range(U.shape[0]):
                q[i] = xhat[i] + U[k]
                value = ekf_objective(problem.belief, problem.model, q, problem.weights)
                if value.total[0] < best_value:
                    best_value, best, best_values = value.total[0], k, value
            chosen[i] = U[best]
            q[i] = xhat[i] + U[best]
        return _result(best_values, chosen, xhat.shape[0] * U.shape[0])


def _result(values, chosen: np.ndarray, evaluations: int) -> PlanResult:
    """The result from f's values (each (1,)) at the final configuration."""
    return PlanResult(
        planner="greedy",
        controls=chosen,
        objective=float(values.total[0]),
        trace_robots=float(values.trace_robots[0]),
        trace_targets=float(values.trace_targets[0]),
        evaluations=evaluations,
        time_ms=0.0,
    )
