r"""A sensor plugin: the contract is a factory ``factory(model) -> PairSensor`` taking the
scenario's ``model:`` block (:class:`safetrack.config.ModelConfig`, for its noise
parameters) and returning a :class:`safetrack.models.sensors.PairSensor`: ``h``,
``jacobian``, ``noise_variances`` and ``information`` of the offset
:math:`\Delta = p_{observed} - p_{observer}`, broadcast over leading dimensions, with
information = H^T R^-1 H, the same at :math:`-\Delta`. safetrack checks these at a few
offsets when it builds the sensor."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safetrack.config import ModelConfig
from safetrack.models.sensors import PairSensor

# How much larger the along-y error is than the along-x one.
Y_TO_X = 3.0


@dataclass(frozen=True)
class AxisRelative(PairSensor):
    r"""Relative position with axis-dependent noise: :math:`h = \Delta`, :math:`H = I_2`,
    :math:`R = \operatorname{diag}(\sigma_x^2, \sigma_y^2)`, the same at every distance
    (a sensor whose resolution along the world's y axis is coarser than along x)."""

    std_x: float  # m
    std_y: float  # m
    name = "axis_relative"
    dim = 2
    angular = (False, False)
    linear = True
    position_independent = True
    isotropic = False  # std_x != std_y: the information is not a multiple of I2

    def h(self, delta):
        return np.asarray(delta, dtype=float).copy()

    def jacobian(self, delta):
        delta = np.asarray(delta)
        return np.broadcast_to(np.eye(2), delta.shape[:-1] + (2, 2)).copy()

    def noise_variances(self, delta):
        delta = np.asarray(delta)
        return np.broadcast_to([self.std_x**2, self.std_y**2], delta.shape).astype(float)

    def information(self, delta):
        # Elementwise only (no linear algebra), so that it also runs on the NLP planners'
        # automatic-differentiation scalars: diag(1 / std_x^2, 1 / std_y^2) at any offset.
        zero = 0.0 * delta[..., 0]
        xx, yy = zero + 1.0 / self.std_x**2, zero + 1.0 / self.std_y**2
        return np.stack([xx, zero, zero, yy], axis=-1).reshape(xx.shape + (2, 2))


def axis_relative(model: ModelConfig) -> AxisRelative:
    """The sensor with sigma_x = model.relative.std0 and sigma_y = Y_TO_X sigma_x."""
    std = model.relative.std0
    return AxisRelative(std_x=std, std_y=Y_TO_X * std)
