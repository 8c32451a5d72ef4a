"""State estimation: the belief and the EKFs that update it."""

from safetrack.estimation.belief import Belief

__all__ = ["Belief"]
