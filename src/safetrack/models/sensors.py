r"""Sensor models (reference 2.2).

A pair sensor measures an observed body from an observer; every model here depends on the
two positions only through :math:`\Delta = p_{observed} - p_{observer}`, so the Jacobian
with respect to the observer is the negative of the one with respect to the observed body.
All noise covariances are diagonal; they are given as variances ``(..., dim)`` evaluated at
the distance :math:`d = |\Delta|`.

Where a distance would stand in a Jacobian's denominator, the softened distance
:math:`d_s = \sqrt{d^2 + s^2}` stands instead, so that the information a sensor gives
stays finite when two bodies share a planar position.

All functions broadcast over leading dimensions. :meth:`PairSensor.information` uses
only elementwise arithmetic, so it also runs on object arrays of automatic-differentiation
scalars (the NLP planner relies on this).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from safetrack.config import ModelConfig
from safetrack.errors import InputError
from safetrack.registry import SENSORS, load, say_error, source


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped to (-pi, pi]."""
    wrapped = np.mod(angle + np.pi, 2.0 * np.pi) - np.pi
    return np.where(wrapped == -np.pi, np.pi, wrapped)


def _sym2(xx: np.ndarray, xy: np.ndarray, yy: np.ndarray) -> np.ndarray:
    """The symmetric (..., 2, 2) matrix [[xx, xy], [xy, yy]] of three same-shape arrays."""
    return np.stack([xx, xy, xy, yy], axis=-1).reshape(xx.shape + (2, 2))


class PairSensor(ABC):
    """A measurement z = h(Delta) + n, n ~ N(0, diag(noise_variances(|Delta|)))."""

    name: str
    dim: int  # measurement dimension
    angular: tuple[bool, ...]  # which components are angles (residuals wrapped)
    linear: bool  # h linear in Delta with distance-independent Jacobian
    position_independent: bool = False  # information the same wherever the bodies are
    # Every model here has information(-Delta) == information(Delta) (each is a quadratic
    # form in Delta), so a pair's two ordered measurements inform alike: the planner's pair
    # weights rely on it (tests/models/test_sensors.py checks it for every sensor).
    # information(Delta) = weight(|Delta|^2) I2 (the planner can then work on N x N blocks).
    isotropic: bool = False

    @abstractmethod
    def h(self, delta: np.ndarray) -> np.ndarray:
        """Predicted measurement (..., dim) for Delta (..., 2)."""

    @abstractmethod
    def jacobian(self, delta: np.ndarray) -> np.ndarray:
        """dh/dp_observed (..., dim, 2); dh/dp_observer is its negative."""

    @abstractmethod
    def noise_variances(self, delta: np.ndarray) -> np.ndarray:
        """Diagonal of R (..., dim) at the distance |Delta|."""

    @abstractmethod
    def information(self, delta: np.ndarray) -> np.ndarray:
        """H^T R^-1 H (..., 2, 2): the information one measurement gives on p_observed."""

    def weight(self, d2: np.ndarray) -> np.ndarray:
        """For an isotropic sensor, w (...,) with information = w I2 at squared distance
        d2 (...,) (elementwise)."""
        raise NotImplementedError(f"the {self.name} sensor's information is not isotropic")

    def residual(self, z: np.ndarray, z_predicted: np.ndarray) -> np.ndarray:
        """z - z_predicted with angular components wrapped to (-pi, pi]."""
        r = z - z_predicted
        if any(self.angular):
            mask = np.array(self.angular)
            r = np.where(mask, wrap_angle(r), r)
        return r


@dataclass(frozen=True)
class Relative(PairSensor):
    r"""The paper's "linear sensor": :math:`h = \Delta`, :math:`H = I_2`,
    :math:`R = (\sigma_0^2 + \alpha d^2) I_2`."""

    std0: float
    alpha: float
    name = "relative"
    dim = 2
    angular = (False, False)
    linear = True
    isotropic = True

    def h(self, delta):
        return np.asarray(delta, dtype=float).copy()

    def jacobian(self, delta):
        delta = np.asarray(delta)
        return np.broadcast_to(np.eye(2), delta.shape[:-1] + (2, 2)).copy()

    def _variance(self, d2):
        return self.std0**2 + self.alpha * d2

    def noise_variances(self, delta):
        delta = np.asarray(delta)
        v = self._variance(delta[..., 0] ** 2 + delta[..., 1] ** 2)
        return np.stack([v, v], axis=-1)

    def weight(self, d2):
        return 1.0 / self._variance(d2)

    def information(self, delta):
        w = self.weight(delta[..., 0] ** 2 + delta[..., 1] ** 2)
        return w[..., None, None] * np.eye(2)

    @property
    def position_independent(self) -> bool:
        return self.alpha == 0.0


@dataclass(frozen=True)
class RangeBearing(PairSensor):
    r"""Range and bearing: :math:`h = (d, \operatorname{atan2}(\Delta_y, \Delta_x))`,
    :math:`H = [\Delta^T / d_s;\ (-\Delta_y, \Delta_x) / d_s^2]`,
    :math:`R = \operatorname{diag}(\sigma_{r0}^2 + \alpha_r d^2,\ \sigma_{b0}^2 + \alpha_b d^2)`.

    ``use_range`` / ``use_bearing`` select the range-only and bearing-only variants.
    """

    range_std0: float
    range_alpha: float
    bearing_std0: float
    bearing_alpha: float
    softening: float
    use_range: bool = True
    use_bearing: bool = True
    linear = False
    position_independent = False

    @property
    def name(self) -> str:  # type: ignore[override]
        if self.use_range and self.use_bearing:
            return "range_bearing"
        return "range_only" if self.use_range else "bearing_only"

    @property
    def dim(self) -> int:  # type: ignore[override]
        return int(self.use_range) + int(self.use_bearing)

    @property
    def angular(self) -> tuple[bool, ...]:  # type: ignore[override]
        return (False,) * self.use_range + (True,) * self.use_bearing

    def h(self, delta):
        delta = np.asarray(delta, dtype=float)
        out = np.empty(delta.shape[:-1] + (self.dim,))
        if self.use_range:
            out[..., 0] = np.hypot(delta[..., 0], delta[..., 1])
        if self.use_bearing:
            out[..., -1] = np.arctan2(delta[..., 1], delta[..., 0])
        return out

    def jacobian(self, delta):
        delta = np.asarray(delta, dtype=float)
        dx, dy = delta[..., 0], delta[..., 1]
        ds2 = dx**2 + dy**2 + self.softening**2
        out = np.empty(delta.shape[:-1] + (self.dim, 2))
        if self.use_range:
            ds = np.sqrt(ds2)
            out[..., 0, 0], out[..., 0, 1] = dx / ds, dy / ds
        if self.use_bearing:
            out[..., -1, 0], out[..., -1, 1] = -dy / ds2, dx / ds2
        return out

    def _variances(self, d2):
        return (
            self.range_std0**2 + self.range_alpha * d2,
            self.bearing_std0**2 + self.bearing_alpha * d2,
        )

    def noise_variances(self, delta):
        delta = np.asarray(delta, dtype=float)
        var_range, var_bearing = self._variances(delta[..., 0] ** 2 + delta[..., 1] ** 2)
        out = np.empty(delta.shape[:-1] + (self.dim,))
        if self.use_range:
            out[..., 0] = var_range
        if self.use_bearing:
            out[..., -1] = var_bearing
        return out

    def information(self, delta):
        # H^T R^-1 H = Delta Delta^T / (d_s^2 var_r) + Delta_perp Delta_perp^T / (d_s^4 var_b):
        # the two rows of H are orthogonal, so no square root is needed.
        dx, dy = delta[..., 0], delta[..., 1]
        xx, yy = dx * dx, dy * dy
        d2 = xx + yy
        ds2 = d2 + self.softening**2
        var_range, var_bearing = self._variances(d2)
        if not self.use_bearing:  # range only: Delta Delta^T / (d_s^2 var_r)
            c = 1.0 / (ds2 * var_range)
            return _sym2(xx * c, dx * dy * c, yy * c)
        c_bearing = 1.0 / (ds2 * ds2 * var_bearing)
        if not self.use_range:  # bearing only: Delta_perp Delta_perp^T / (d_s^4 var_b)
            return _sym2(yy * c_bearing, -(dx * dy * c_bearing), xx * c_bearing)
        c_range = 1.0 / (ds2 * var_range)
        return _sym2(
            xx * c_range + yy * c_bearing,
            dx * dy * (c_range - c_bearing),
            yy * c_range + xx * c_bearing,
        )


def make_pair_sensor(name: str, model: ModelConfig) -> PairSensor:
    """The pair sensor called ``name``, its noise parameters taken from ``model``; a name
    that is not built in is a plugin's (reference 4.1): its entry point names a factory,
    ``factory(model) -> PairSensor``, whose sensor :func:`check_sensor` checks."""
    if name not in SENSORS:
        return _plugin_sensor(name, model)
    if name == "relative":
        return Relative(model.relative.std0, model.relative.alpha)
    rb = model.range_bearing
    return RangeBearing(
        rb.range_std0,
        rb.range_alpha,
        rb.bearing_std0,
        rb.bearing_alpha,
        model.softening,
        use_range=name in ("range_bearing", "range_only"),
        use_bearing=name in ("range_bearing", "bearing_only"),
    )


def _plugin_sensor(name: str, model: ModelConfig) -> PairSensor:
    try:
        factory = load("sensor", name)
    except ValueError as error:
        raise InputError(str(error)) from None
    where = f"sensor {name!r} ({source('sensor', name)})"
    try:
        sensor = factory(model)
    except Exception as error:  # its signature or its code: the plugin's to fix
        raise InputError(f"{where}: factory(model) failed: {say_error(error)}") from None
    if not isinstance(sensor, PairSensor):
        raise InputError(f"{where}: its factory returned {type(sensor).__name__}, not a PairSensor")
    problem = check_sensor(sensor)
    if problem:
        raise InputError(f"{where}: {problem}")
    return sensor


# Offsets a sensor is checked at: no two the same distance, none zero, none on an axis.
_PROBE = np.array([[3.0, 4.0], [-2.0, 0.5], [0.7, -6.0]])


def check_sensor(sensor: PairSensor) -> str | None:
    """What breaks the PairSensor contract at a few offsets, or None: shapes, finite
    values, positive variances, information = H^T R^-1 H, symmetric, the same for -Delta,
    and what ``linear``, ``isotropic`` and ``position_independent`` promise."""
    dim, angular = getattr(sensor, "dim", None), getattr(sensor, "angular", None)
    if not isinstance(dim, int) or dim < 1:
        return f"dim must be a positive int, got {dim!r}"
    if not isinstance(angular, tuple) or len(angular) != dim:
        return f"angular must be a tuple of {dim} bools, got {angular!r}"
    delta = _PROBE
    try:
        parts = {
            "h": np.asarray(sensor.h(delta), dtype=float),
            "jacobian": np.asarray(sensor.jacobian(delta), dtype=float),
            "noise_variances": np.asarray(sensor.noise_variances(delta), dtype=float),
            "information": np.asarray(sensor.information(delta), dtype=float),
            "information(-delta)": np.asarray(sensor.information(-delta), dtype=float),
        }
    except Exception as error:
        return f"fails on offsets {delta.tolist()}: {say_error(error)}"
    k = len(delta)
    shapes = {
        "h": (k, dim),
        "jacobian": (k, dim, 2),
        "noise_variances": (k, dim),
        "information": (k, 2, 2),
        "information(-delta)": (k, 2, 2),
    }
    for part, shape in shapes.items():
        if parts[part].shape != shape:
            return f"{part} of {k} offsets has shape {parts[part].shape}, not {shape}"
        if not np.all(np.isfinite(parts[part])):
            return f"{part} is not finite at offsets {delta.tolist()}"
    J, var, info = parts["jacobian"], parts["noise_variances"], parts["information"]
    if not np.all(var > 0):
        return "noise_variances must be positive"
    close = lambda a, b: np.allclose(a, b, rtol=1e-6, atol=1e-12 * np.abs(b).max())  # noqa: E731
    if not close(info, np.einsum("kmi,km,kmj->kij", J, 1.0 / var, J)):
        return "information is not H^T R^-1 H (jacobian, noise_variances)"
    if not close(parts["information(-delta)"], info):
        return "information(-delta) differs from information(delta)"
    if sensor.linear and not (
        close(J, np.broadcast_to(J[:1], J.shape))
        and close(
            parts["h"][1:] - parts["h"][:1], np.einsum("mi,ki->km", J[0], delta[1:] - delta[:1])
        )
    ):
        return "linear, but h is not linear in the offset with one jacobian"
    if sensor.isotropic:
        weight = np.asarray(sensor.weight(np.sum(delta**2, axis=-1)), dtype=float)
        if weight.shape != (k,) or not close(info, weight[:, None, None] * np.eye(2)):
            return "isotropic, but information is not weight(d^2) I2"
    if sensor.position_independent and not close(info, np.broadcast_to(info[:1], info.shape)):
        return "position_independent, but information depends on the offset"
    return None
