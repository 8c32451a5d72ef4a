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
    """The target model called ``name``; a name that is not built in is a plugin's
    (reference 4.1): its entry point names a factory, ``factory(std, dt) -> TargetMotion``
    (``std`` = model.target_process_std), whose A and Q are checked: d x d with d = 2
    (position) or 4 (position, velocity), finite, Q symmetric positive semi-definite."""
    if name == "constant_velocity":
        return constant_velocity(std, dt)
    if name == "random_walk":
        return random_walk(std)
    return _plugin_motion(name, std, dt)


def _plugin_motion(name: str, std: float, dt: float) -> TargetMotion:
    from safetrack.errors import InputError
    from safetrack.registry import load, say_error, source

    try:
        factory = load("motion", name)
    except ValueError as error:
        raise InputError(str(error)) from None
    where = f"target motion model {name!r} ({source('motion', name)})"
    try:
        motion = factory(std, dt)
    except Exception as error:  # its signature or its code: the plugin's to fix
        raise InputError(f"{where}: factory(std, dt) failed: {say_error(error)}") from None
    if not isinstance(motion, TargetMotion):
        raise InputError(
            f"{where}: its factory returned {type(motion).__name__}, not a TargetMotion"
        )
    A, Q = np.asarray(motion.A), np.asarray(motion.Q)
    d = A.shape[0] if A.ndim == 2 else 0
    if d not in (2, 4) or A.shape != (d, d) or Q.shape != (d, d):
        raise InputError(
            f"{where}: A and Q must be 2 x 2 (position) or 4 x 4 (position, velocity), got "
            f"{A.shape} and {Q.shape}"
        )
    if A.dtype.kind != "f" or Q.dtype.kind != "f" or not np.all(np.isfinite(A) & np.isfinite(Q)):
        raise InputError(f"{where}: A and Q must be finite float arrays")
    scale = max(1.0, float(np.abs(Q).max()))
    if (
        not np.allclose(Q, Q.T, rtol=0, atol=1e-12 * scale)
        or np.linalg.eigvalsh(Q).min() < -1e-12 * scale
    ):
        raise InputError(f"{where}: Q must be symmetric positive semi-definite")
    # The motion's name is the one the scenario gave (messages quote it).
    return TargetMotion(name, A, Q)
