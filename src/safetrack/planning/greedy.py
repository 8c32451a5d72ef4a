"""The paper's Algorithm 1: greedy control input selection (DESIGN 2.6)."""

from __future__ import annotations

import numpy as np

from safetrack.planning.base import Planner, PlanningProblem, PlanResult
from safetrack.planning.reference import ekf_objective


class GreedyPlanner(Planner):
    """Robots choose in index order 0..N-1. While robot i chooses, robots < i sit at
    ``xhat + chosen input``, robot i at ``xhat + candidate`` and robots > i at ``xhat``
    (zero input); robot i keeps the first candidate with the strictly smallest f.

    All of robot i's candidates are evaluated in one batched call. What does not move in
    round i is kept from round to round: the targets' information from the other robots,
    and the robot block Lambda_R of the current configuration, in which only robot i's
    pairs change per candidate.
    ``batched=False`` is the paper's way instead: every candidate's f computed one at a
    time by the EKF's Joseph-form covariance update (:mod:`safetrack.planning.reference`);
    the same decisions, kept as the benchmark's baseline.
    """

    name = "greedy"

    def __init__(self, config, batched: bool = True):
        super().__init__(config)
        self.batched = batched

    def choose(self, problem: PlanningProblem, rng: np.random.Generator) -> PlanResult:
        U = problem.candidates  # (C, 2)
        xhat = problem.belief.robot_mean  # (N, 2)
        n, c = xhat.shape[0], U.shape[0]
        q = xhat.copy()  # the configuration of the current round
        chosen = np.zeros_like(xhat)
        if not self.batched:
            return self._choose_one_at_a_time(problem, U, xhat, chosen)
        objective = problem.objective()
        contributions = objective.target_pair_information(q)  # (N, M, 2, 2)
        total = contributions.sum(axis=0)  # (M, 2, 2)
        W = objective.pair_weights(q[None])[0]  # (N, N, 2, 2) robot pairs at q
        Lambda = objective.assemble(W[None])[0]  # (2N, 2N) Lambda_R at q
        for i in range(n):
            others = total - contributions[i]
            positions = xhat[i] + U  # (C, 2)
            candidate_info = objective.target_pair_information(positions[:, None, :])[:, 0]
            trace_targets = objective.target_traces(others + candidate_info)
            trace_robots, moved, W_i = objective.robot_traces_moving(Lambda, W, q, i, positions)
            values = objective.combine(trace_robots, trace_targets)
            best = int(np.argmin(values.total))  # first occurrence = first strict minimum
            chosen[i] = U[best]
            q[i] = positions[best]
            contributions[i] = candidate_info[best]
            total = others + contributions[i]
            W[i, :] = W_i[best]
            W[:, i] = W_i[best]
            if moved is not None:
                Lambda = moved[best]
        return _result(values, best, chosen, n * c)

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
        return _result(best_values, 0, chosen, xhat.shape[0] * U.shape[0])


def _result(values, index: int, chosen: np.ndarray, evaluations: int) -> PlanResult:
    # The last round's winner is evaluated at the final configuration: its f is the answer.
    return PlanResult(
        planner="greedy",
        controls=chosen,
        objective=float(values.total[index]),
        trace_robots=float(values.trace_robots[index]),
        trace_targets=float(values.trace_targets[index]),
        evaluations=evaluations,
        time_ms=0.0,
    )
