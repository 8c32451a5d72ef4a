r"""Motion models (reference 2.1).

Robots: :math:`p_i(t) = p_i(t-1) + u_i(t-1) + w`, :math:`w \sim N(0, q_r^2 I_2)`
(the paper's eq. 1 with A = B = G = I; u is the displacement commanded for the step).

Targets, as the estimator models them, without knowledge of their own inputs:

- ``random_walk``: state p (2), :math:`A = I_2`, :math:`Q = q_t^2 I_2`;
- ``constant_velocity``: state (p, v) (4), :math:`A = [[I, \delta t I], [0, I]]`,
  white-noise acceleration of intensity :math:`q_t^2`:
  :math:`Q = q_t^2 [[\delta t^3/3 I, \delta t^2/2 I], [\delta t^2/2 I, \delta t I]]`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TargetMotion:
    """Linear Gaussian target motion x(t) = A x(t-1) + w, w ~ N(0, Q)."""

    name: str
    A: np.ndarray  # (d, d)
    Q: np.ndarray  # (d, d)

    @property
    def dim(self) -> int:
        return self.A.shape[0]

    def predict(self, mean: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Prior of every target: mean (M, d) -> A mean, cov (M, d, d) -> A cov A^T + Q."""
        return mean @ self.A.T, self.A @ cov @ self.A.T + self.Q


def random_walk(std: float) -> TargetMotion:
    return TargetMotion("random_walk", np.eye(2), std**2 * np.eye(2))


def constant_velocity(std: float, dt: float) -> TargetMotion:
    eye = np.eye(2)
    A = np.block([[eye, dt * eye], [0 * eye, eye]])
    Q = std**2 * np.block([[dt**3 / 3 * eye, dt**2 / 2 * eye], [dt**2 / 2 * eye, dt * eye]])
    return TargetMotion("constant_velocity", A, Q)


def target_motion(name: str, std: float, dt: float) -> TargetMotion:
    return constant_velocity(std, dt) if name == "constant_velocity" else random_walk(std)
