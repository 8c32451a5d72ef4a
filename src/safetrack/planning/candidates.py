"""Each robot's discrete input set U (reference 2.5)."""

from __future__ import annotations

import numpy as np

from safetrack.config import CandidatesConfig


def candidate_inputs(config: CandidatesConfig, magnitude: float | None = None) -> np.ndarray:
    """U as a (C, 2) array of displacements (m per step).

    Order: the zero input (if ``include_zero``), then the ring
    ``magnitude * (cos th_k, sin th_k)``, th_k = 2 pi k / K for k = 0..K-1, then each
    extra ring of ``magnitudes`` in the same heading order. ``magnitude`` overrides the
    configured one (the closed loop passes u_max).
    """
    radius = config.magnitude if magnitude is None else magnitude
    if radius is None:
        raise ValueError("planner.candidates.magnitude: required here (no u_max to default to)")
    theta = 2.0 * np.pi * np.arange(config.headings) / config.headings
    ring = np.stack([np.cos(theta), np.sin(theta)], axis=-1)
    rings = [r * ring for r in (radius, *config.magnitudes)]
    zero = [np.zeros((1, 2))] if config.include_zero else []
    return np.concatenate(zero + rings)


def closed_loop_inputs(config: CandidatesConfig, u_max: float) -> np.ndarray:
    """U of a closed-loop run: the configured magnitude, else the speed limit u_max."""
    return candidate_inputs(config, u_max if config.magnitude is None else config.magnitude)
