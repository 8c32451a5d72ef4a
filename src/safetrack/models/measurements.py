"""One step's measurements, and how the world draws them from the true states.

Noise is drawn from R evaluated at the *true* distance (reference 2.2); the estimator later
evaluates h, H and R at its own estimates. Every array is drawn in full, whatever the
validity masks say, so that the random stream does not depend on which pairs are in range.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safetrack.models import SystemModel
from safetrack.models.sensors import wrap_angle


@dataclass(frozen=True)
class Measurements:
    """gps: (N, 2) m, gps_valid: (N,)
    robots: (N, N, m_r), robots[i, j] = robot i's measurement of robot j; robots_valid (N, N)
    targets: (N, M, m_t), targets[i, j] = robot i's measurement of target j; targets_valid (N, M)
    """

    gps: np.ndarray
    gps_valid: np.ndarray
    robots: np.ndarray
    robots_valid: np.ndarray
    targets: np.ndarray
    targets_valid: np.ndarray


def draw_measurements(
    model: SystemModel,
    robot_positions: np.ndarray,
    target_positions: np.ndarray,
    rng: np.random.Generator,
) -> Measurements:
    """Noisy measurements of the true robot (N, 2) and target (M, 2) positions."""
    n = robot_positions.shape[0]
    gps = robot_positions + np.sqrt(model.gps_var) * rng.standard_normal((n, 2))

    delta_rr = robot_positions[None, :, :] - robot_positions[:, None, :]  # (N, N, 2) j - i
    z_rr = _draw(model.robot_sensor, delta_rr, rng)
    robots_valid = model.in_range(delta_rr) & ~np.eye(n, dtype=bool)

    delta_rt = target_positions[None, :, :] - robot_positions[:, None, :]  # (N, M, 2)
    z_rt = _draw(model.target_sensor, delta_rt, rng)
    return Measurements(
        gps=gps,
        gps_valid=model.gps_mask(n),
        robots=z_rr,
        robots_valid=robots_valid,
        targets=z_rt,
        targets_valid=model.in_range(delta_rt),
    )


def _draw(sensor, delta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    std = np.sqrt(sensor.noise_variances(delta))
    z = sensor.h(delta) + std * rng.standard_normal(std.shape)
    if any(sensor.angular):
        z = np.where(np.array(sensor.angular), wrap_angle(z), z)
    return z
