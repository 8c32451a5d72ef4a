"""The paper's Algorithm 1: greedy control input selection (DESIGN 2.6)."""

from __future__ import annotations

import numpy as np

from safetrack.planning.base import Planner, PlanningProblem, PlanResult
from safetrack.planning.reference import ekf_objective


class GreedyPlanner(Planner):
    """Robots choose in index order 0..N-1. While robot i chooses, robots < i sit at
    ``xhat + chosen input``, robot i at ``xhat + candidate`` and robots > i at ``xhat``
    (zero input); robot i keeps the first candidate with the strictly smallest f.

    All of robot i's candidates are evaluated in one batched call. The targets'
    information from every candidate position of every robot is computed once per
    decision; the summed information from the other robots and the robot block Lambda_R of
    the current configuration are carried from round to round, and in Lambda_R only robot
    i's pairs change per candidate.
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
        chosen = np.zeros_like(xhat)
        if not self.batched:
            return self._choose_one_at_a_time(problem, U, xhat, chosen)
        objective = problem.objective()
        # Every position a robot can take this decision: its C candidates, then (index C)
        # where it stands until its round. The targets' information from each, computed once.
        positions = np.concatenate([xhat[:, None, :] + U, xhat[:, None, :]], axis=1)
        information = objective.target_pair_information(positions)  # (N, C+1, M, 2, 2)
        measured = information[:, c].sum(axis=0)  # (M, 2, 2) from the configuration q
        q = xhat.copy()  # the configuration of the current round
        moves_robot_block = objective.fixed_robot_trace is None
        if moves_robot_block:
            Lambda = objective.robot_information(q[None])[0]  # (bN, bN) Lambda_R at q
        for i in range(n):
            others = measured - information[i, c]
            trace_targets = objective.target_traces(others + information[i, :c])
            if moves_robot_block:
                # Robot i's pair weights with every robot at q, for each of its positions.
                W_i = objective.weights_between(positions[i][:, None, :], q[None])
                W_i[:, i] = 0.0
                trace_robots, moved = objective.robot_traces_moving(Lambda, i, W_i[:c] - W_i[c])
            else:
                trace_robots = np.full(c, objective.fixed_robot_trace)
            values = objective.combine(trace_robots, trace_targets)
            best = int(np.argmin(values.total))  # first occurrence = first strict minimum
            chosen[i] = U[best]
            q[i] = positions[i, best]
            measured = others + information[i, best]
            if moves_robot_block:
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
