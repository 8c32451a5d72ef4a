r"""A target motion plugin: the contract is a factory ``factory(std, dt) -> TargetMotion``
taking ``model.target_process_std`` and the scenario's ``dt`` and returning a
:class:`safetrack.models.motion.TargetMotion`, the linear Gaussian model
x(t) = A x(t-1) + w, w ~ N(0, Q), of a state of 2 (position) or 4 (position, velocity)
numbers; safetrack checks A and Q (shapes, finite, Q symmetric positive semi-definite)."""

from __future__ import annotations

import math

import numpy as np

from safetrack.models.motion import TargetMotion

TAU = 5.0  # s, the time over which a target's velocity decays by the factor e


def damped_velocity(std: float, dt: float) -> TargetMotion:
    r"""Nearly constant velocity that decays towards rest: state (p, v),
    :math:`p(t) = p(t-1) + \delta t\, v(t-1)`, :math:`v(t) = \rho\, v(t-1)` with
    :math:`\rho = e^{-\delta t / \tau}`, plus the constant-velocity model's white-noise
    acceleration of intensity :math:`q_t^2` (``std``):
    :math:`Q = q_t^2 [[\delta t^3/3\, I, \delta t^2/2\, I], [\delta t^2/2\, I, \delta t\, I]]`.
    :math:`\tau \to \infty` gives safetrack's ``constant_velocity``."""
    eye = np.eye(2)
    rho = math.exp(-dt / TAU)
    A = np.block([[eye, dt * eye], [0 * eye, rho * eye]])
    Q = std**2 * np.block([[dt**3 / 3 * eye, dt**2 / 2 * eye], [dt**2 / 2 * eye, dt * eye]])
    return TargetMotion("damped_velocity", A, Q)
