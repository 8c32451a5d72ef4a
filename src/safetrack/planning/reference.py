"""f computed the paper's way: by the EKF's own Joseph-form covariance update, one
configuration at a time (its Algorithm 1, line 6).

This is the unbatched reference. It shares no code with the information form of
:mod:`safetrack.planning.objective` beyond the sensor models, so the two check each other
(tests: 1e-9 relative), and it is the baseline that ``safetrack bench`` times greedy
against.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from safetrack.estimation.belief import Belief
from safetrack.estimation.ekf import predict, update_robots, update_targets
from safetrack.models import SystemModel
from safetrack.models.measurements import Measurements
from safetrack.planning.objective import ObjectiveValues


def ekf_objective(
    belief: Belief, model: SystemModel, q: np.ndarray, weights: tuple[float, float] = (1.0, 1.0)
) -> ObjectiveValues:
    """f and both traces (each (1,)) after one EKF step with the robots moved to q (N, 2),
    linearised at q and the predicted target means; the covariance needs no z values, so
    the measurements are their own predictions. Single-pass updates (the objective's
    linearisation), whatever ``ekf_iterations`` says."""
    n, m = belief.n_robots, belief.n_targets
    single_pass = dataclasses.replace(model, ekf_iterations=1)
    prior = predict(belief, q - belief.robot_mean, single_pass)
    delta_rr = q[None, :, :] - q[:, None, :]
    delta_rt = prior.target_mean[None, :, :2] - q[:, None, :]
    z = Measurements(
        gps=q.copy(),
        gps_valid=model.gps_mask(n),
        robots=model.robot_sensor.h(delta_rr).reshape(n, n, model.robot_sensor.dim),
        robots_valid=model.in_range(delta_rr) & ~np.eye(n, dtype=bool),
        targets=model.target_sensor.h(delta_rt).reshape(n, m, model.target_sensor.dim),
        targets_valid=model.in_range(delta_rt),
    )
    _, P_R = update_robots(prior.robot_mean, prior.robot_cov, z, single_pass)
    _, P_T = update_targets(prior.target_mean, prior.target_cov, q, z, single_pass)
    trace_robots = np.array([np.trace(P_R)])
    trace_targets = np.array([np.trace(P_T[:, :2, :2], axis1=1, axis2=2).sum()])
    total = weights[0] * trace_robots + weights[1] * trace_targets
    return ObjectiveValues(total, trace_robots, trace_targets)
