"""State estimation: the belief and the EKFs that update it."""

from safetrack.estimation.belief import Belief


def make_estimator(model):
    """The estimator ``model.config.estimator`` names: the paper's decoupled EKF or the
    joint one; both have ``predict(belief, u)`` and ``update(belief, z)``."""
    if model.config.estimator == "joint":
        from safetrack.estimation.joint import JointEKF

        return JointEKF(model)
    from safetrack.estimation.ekf import DecoupledEKF

    return DecoupledEKF(model)


__all__ = ["Belief", "make_estimator"]
