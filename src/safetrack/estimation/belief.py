"""The estimator's belief: what the planner and the safety filter are allowed to see."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Belief:
    """Gaussian belief over robots and targets (reference 2.3, decoupled form).

    robot_mean: (N, 2) m
    robot_cov: (2N, 2N) m^2, full (relative measurements correlate robots)
    target_mean: (M, d) target states, d = 2 (p) or 4 (p, v)
    target_cov: (M, d, d), one block per target (targets are mutually independent)
    joint_cov: ((2N + M d), (2N + M d)) or None: the full covariance of the joint EKF,
        whose robot_cov and target_cov are then its marginal blocks
    """

    robot_mean: np.ndarray
    robot_cov: np.ndarray
    target_mean: np.ndarray
    target_cov: np.ndarray
    joint_cov: np.ndarray | None = None

    @property
    def n_robots(self) -> int:
        return self.robot_mean.shape[0]

    @property
    def n_targets(self) -> int:
        return self.target_mean.shape[0]

    @property
    def target_positions(self) -> np.ndarray:
        """(M, 2) m: the position part of each target's mean."""
        return self.target_mean[:, :2]

    @property
    def target_position_cov(self) -> np.ndarray:
        """(M, 2, 2) m^2: the position block of each target's covariance."""
        return self.target_cov[:, :2, :2]

    def robot_block(self, i: int, j: int) -> np.ndarray:
        """The (2, 2) block Cov(p_i, p_j) of the robots' covariance."""
        return self.robot_cov[2 * i : 2 * i + 2, 2 * j : 2 * j + 2]
