"""The kinematic robot backend (reference 2.1): p(t) = p(t-1) + u + w, w ~ N(0, q_r^2 I)."""

from __future__ import annotations

import numpy as np


class KinematicRobots:
    """True robot positions (N, 2) m advanced by single-integrator kinematics."""

    def __init__(self, positions: np.ndarray, process_std: float):
        self.positions = np.array(positions, dtype=float)
        self.process_std = process_std

    def advance(self, u: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Apply the displacements u (N, 2) for one step; returns the new positions."""
        noise = self.process_std * rng.standard_normal(self.positions.shape)
        self.positions = self.positions + u + noise
        return self.positions
