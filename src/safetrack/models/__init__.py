"""The system's models: how robots and targets move and what the sensors measure.

:class:`SystemModel` gathers them, built once from a :class:`~safetrack.config.ModelConfig`;
the world, the estimator and the planners all read the same instance.
GPS is the simplest sensor and lives here as two numbers: h(p) = p, H = I2,
R = gps_std^2 I2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safetrack.config import ModelConfig
from safetrack.models.motion import TargetMotion, target_motion
from safetrack.models.sensors import PairSensor, make_pair_sensor


@dataclass(frozen=True)
class SystemModel:
    robot_process_var: float  # q_r^2, m^2 per step
    target_motion: TargetMotion
    gps_var: float  # gps_std^2, m^2
    gps_denied: frozenset[int]
    robot_sensor: PairSensor  # robot i observes robot j
    target_sensor: PairSensor  # robot i observes target j
    sensing_range: float | None  # m; None = unlimited
    ekf_iterations: int
    config: ModelConfig

    @classmethod
    def from_config(cls, config: ModelConfig, dt: float = 1.0) -> SystemModel:
        return cls(
            robot_process_var=config.robot_process_std**2,
            target_motion=target_motion(config.target_model, config.target_process_std, dt),
            gps_var=config.gps_std**2,
            gps_denied=frozenset(config.gps_denied),
            robot_sensor=make_pair_sensor(config.robot_sensor, config),
            target_sensor=make_pair_sensor(config.target_sensor, config),
            sensing_range=config.sensing_range,
            ekf_iterations=config.ekf_iterations,
            config=config,
        )

    def gps_mask(self, n_robots: int) -> np.ndarray:
        """(N,) bool: which robots have a GPS fix."""
        mask = np.ones(n_robots, dtype=bool)
        if self.gps_denied:
            mask[[i for i in self.gps_denied if i < n_robots]] = False
        return mask

    def in_range(self, delta: np.ndarray) -> np.ndarray:
        """(...,) bool: which pairs with offsets ``delta`` (..., 2) can measure each other."""
        if self.sensing_range is None:
            return np.ones(np.shape(delta)[:-1], dtype=bool)
        return np.einsum("...i,...i->...", delta, delta) <= self.sensing_range**2


__all__ = ["SystemModel", "TargetMotion", "PairSensor"]
