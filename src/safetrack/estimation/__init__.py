"""State estimation: the belief and the EKFs that update it."""

from dataclasses import replace

import numpy as np

from safetrack.estimation.belief import Belief


def make_estimator(model):
    """The estimator ``model.config.estimator`` names: the paper's decoupled EKF or the
    joint one; both have ``predict(belief, u)`` and ``update(belief, z)``."""
    if model.config.estimator == "joint":
        from safetrack.estimation.joint import JointEKF

        return JointEKF(model)
    from safetrack.estimation.ekf import DecoupledEKF

    return DecoupledEKF(model)


def filter_step(estimator, gate, belief: Belief, z, u=None):
    """One step of the filter: predict by the inputs u (None: no motion, the measurement
    before the first move), screen the GPS fixes
    (:class:`~safetrack.estimation.gps.GpsGate`), update. Returns the posterior and what
    the gate did."""
    predicted = belief if u is None else estimator.predict(belief, u)
    predicted, z, screened = gate.screen(predicted, z)
    return estimator.update(predicted, z), screened


def planning_model(model, gps_used):
    """The model the next plan uses: robots whose last fix did not reach the filter
    (outage, rejected) are planned as without GPS for the coming step too, so that the
    planner values keeping them near their peers. ``gps_used`` (N,) bool: which robots'
    fixes reached the last update."""
    missing = frozenset(int(i) for i in np.flatnonzero(~np.asarray(gps_used, dtype=bool)))
    if missing <= model.gps_denied:
        return model
    return replace(model, gps_denied=model.gps_denied | missing)


__all__ = ["Belief", "filter_step", "make_estimator", "planning_model"]
