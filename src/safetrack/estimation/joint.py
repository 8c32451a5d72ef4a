r"""The joint EKF (beyond the paper; reference 2.3, ``model.estimator: joint``).

One state for the whole problem, :math:`x = (p_1, \dots, p_N, t_1, \dots, t_M)`, with one
full covariance, so that robot and target errors are correlated as they really are. A
robot-target measurement informs both bodies: :math:`H = J\,[-E_{R_i}, E_{T_j}]` (the
decoupled filter keeps only the target's part and treats the robot as known, the term the
paper drops from its ``eq:measurement_error``). Updates are, as in
:mod:`safetrack.estimation.ekf`, the iterated Joseph-form update with a compressed
pseudo-measurement; the belief it returns carries the marginals the planner and the
safety filter read, and the full covariance.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import block_diag

from safetrack.estimation.belief import Belief
from safetrack.estimation.ekf import iterated_update, robot_terms, symmetrize, target_terms
from safetrack.models import SystemModel
from safetrack.models.measurements import Measurements


def joint_covariance(belief: Belief) -> np.ndarray:
    """The belief's full covariance ((2N + M d) square): its own, or the block diagonal of
    its marginals when it has none (a decoupled belief)."""
    if belief.joint_cov is not None:
        return belief.joint_cov
    return block_diag(belief.robot_cov, *belief.target_cov)


def _split(x: np.ndarray, P: np.ndarray, n: int, m: int, d: int) -> Belief:
    robot_mean = x[: 2 * n].reshape(n, 2)
    target_mean = x[2 * n :].reshape(m, d)
    blocks = np.stack(
        [
            P[2 * n + d * j : 2 * n + d * (j + 1), 2 * n + d * j : 2 * n + d * (j + 1)]
            for j in range(m)
        ]
    )
    return Belief(robot_mean, P[: 2 * n, : 2 * n].copy(), target_mean, blocks, joint_cov=P)


class JointEKF:
    """Robots and targets in one EKF with cross covariances."""

    def __init__(self, model: SystemModel):
        self.model = model

    def predict(self, belief: Belief, u: np.ndarray) -> Belief:
        n, m, d = belief.n_robots, belief.n_targets, self.model.target_motion.dim
        motion = self.model.target_motion
        F = block_diag(np.eye(2 * n), *([motion.A] * m))
        Q = block_diag(self.model.robot_process_var * np.eye(2 * n), *([motion.Q] * m))
        x = np.concatenate(
            [(belief.robot_mean + u).ravel(), (belief.target_mean @ motion.A.T).ravel()]
        )
        P = symmetrize(F @ joint_covariance(belief) @ F.T + Q)
        return _split(x, P, n, m, d)

    def update(self, belief: Belief, z: Measurements) -> Belief:
        model = self.model
        n, m, d = belief.n_robots, belief.n_targets, model.target_motion.dim
        size = 2 * n + m * d
        rows_t = 2 * n + d * np.arange(m)  # first index of each target's position

        def measure(x, rows):  # one batch row: the joint state
            robots, targets = x[0, : 2 * n].reshape(n, 2), x[0, 2 * n :].reshape(m, d)
            Lambda = np.zeros((size, size))
            eta = np.zeros(size)
            Lambda[: 2 * n, : 2 * n], eta[: 2 * n], w_r = robot_terms(robots, z, model)
            info, grad, w_t = target_terms(targets[:, :2], robots, z, model)  # (M, N, ...)
            # H = J [-E_robot, E_target]: +info on both diagonal blocks, -info across.
            view = Lambda[: 2 * n, : 2 * n].reshape(n, 2, n, 2)
            view[np.arange(n), :, np.arange(n), :] += info.sum(axis=0)
            for j, row in enumerate(rows_t):
                t = slice(row, row + 2)
                Lambda[t, t] += info[j].sum(axis=0)
                cross = -np.swapaxes(info[j], 0, 1).reshape(2, 2 * n)  # (2, 2N)
                Lambda[t, : 2 * n] += cross
                Lambda[: 2 * n, t] += cross.T
                eta[t] += grad[j].sum(axis=0)
            eta[: 2 * n] -= grad.sum(axis=0).ravel()
            return Lambda[None], eta[None], np.concatenate([w_r, w_t.ravel()])[None]

        def residual(x, rows):
            return measure(x, rows)[2]

        x0 = np.concatenate([belief.robot_mean.ravel(), belief.target_mean.ravel()])[None]
        nonlinear = not (model.robot_sensor.linear and model.target_sensor.linear)
        iterations = model.ekf_iterations if nonlinear else 1
        x, P = iterated_update(x0, joint_covariance(belief)[None], measure, residual, iterations)
        return _split(x[0], P[0], n, m, d)
