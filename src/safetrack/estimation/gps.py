r"""The filter's screen of GPS fixes (reference 8): a chi-square gate with a reset.

Before the update, each fix z_i is tested against the predicted belief: its innovation
:math:`\nu = z_i - \hat p_i` has covariance :math:`S = P_{ii} + \sigma_{gps}^2 I_2`, and
the normalised innovation squared :math:`\nu^T S^{-1} \nu` is chi-square with 2 degrees
of freedom for a consistent filter. A fix above the ``gate`` quantile is rejected (the
textbook validation gate, Bar-Shalom, Li and Kirubarajan, *Estimation with Applications
to Tracking and Navigation*, section 5.4.2). For 2 degrees of freedom the quantile has a
closed form, :math:`\chi^2_2(p) = -2 \ln(1 - p)`.

A gate alone can lock a robot out for good: once its estimate has drifted (or its truth
moved: a robot carried away, a filter that diverged), every true fix is rejected. So a
robot whose fixes were rejected ``reset_after`` times in a row accepts its next fix, its
position covariance first inflated along the innovation, :math:`P_{ii} \leftarrow P_{ii} +
\nu \nu^T` (so the fix is consistent: its statistic becomes d^2 / (1 + d^2) < 1). The
inflation is a positive semi-definite addition, so the covariance stays positive
definite; the update then moves the estimate most of the way to the fix, except where the
robot's peers (relative measurements) say otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from safetrack.config import GpsConfig
from safetrack.estimation.belief import Belief
from safetrack.models.measurements import Measurements


def chi2_quantile_2dof(probability: float) -> float:
    """The chi-square quantile with 2 degrees of freedom: -2 ln(1 - p)."""
    return float(-2.0 * np.log1p(-probability))


@dataclass(frozen=True)
class Screened:
    """What the gate did with one step's fixes: ``used`` (N,) the fixes that reach the
    update, ``rejected`` (N,) the ones it dropped, ``reset`` (N,) the ones it accepted
    after a run of rejections, with the covariance inflated."""

    used: np.ndarray
    rejected: np.ndarray
    reset: np.ndarray

    @property
    def counts(self) -> dict:
        """metrics.csv's GPS columns."""
        return {"gps_fixes": int(self.used.sum()), "gps_rejected": int(self.rejected.sum())}


class GpsGate:
    """Screens each step's fixes against the predicted belief; keeps, per robot, how
    many fixes in a row it has rejected. ``gate`` None accepts every fix."""

    def __init__(self, config: GpsConfig, gps_var: float, n_robots: int):
        self.threshold = None if config.gate is None else chi2_quantile_2dof(config.gate)
        self.reset_after = config.reset_after
        self.gps_var = gps_var
        self.rejected_in_row = np.zeros(n_robots, dtype=int)

    def remove(self, robot: int) -> None:
        """Forget state position ``robot`` (a robot lost to the team)."""
        self.rejected_in_row = np.delete(self.rejected_in_row, robot)

    def screen(self, belief: Belief, z: Measurements) -> tuple[Belief, Measurements, Screened]:
        """The belief (inflated where a reset re-admits a fix), the measurements with the
        rejected fixes removed, and what was done. A step without a fix leaves a robot's
        run of rejections as it was."""
        n = z.gps_valid.size
        valid = z.gps_valid.copy()
        rejected, reset = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        fixes = np.flatnonzero(valid)
        if self.threshold is None or fixes.size == 0:
            return belief, z, Screened(valid, rejected, reset)
        innovation = z.gps[fixes] - belief.robot_mean[fixes]  # (F, 2)
        rows = 2 * fixes[:, None] + np.arange(2)  # (F, 2)
        S = belief.robot_cov[rows[:, :, None], rows[:, None, :]] + self.gps_var * np.eye(2)
        d2 = np.einsum("fi,fi->f", innovation, np.linalg.solve(S, innovation[..., None])[..., 0])
        outside = d2 > self.threshold
        readmit = outside & (self.rejected_in_row[fixes] >= self.reset_after)
        drop = outside & ~readmit
        rejected[fixes[drop]] = True
        reset[fixes[readmit]] = True
        valid[fixes[drop]] = False
        self.rejected_in_row[fixes[drop]] += 1
        self.rejected_in_row[fixes[~drop]] = 0
        if readmit.any():
            belief = _inflated(belief, fixes[readmit], innovation[readmit])
        return belief, replace(z, gps_valid=valid), Screened(valid, rejected, reset)


def _inflated(belief: Belief, robots: np.ndarray, innovation: np.ndarray) -> Belief:
    """``belief`` with nu nu^T added to each robot's position block (also of a joint
    covariance, where the robots come first)."""
    robot_cov = belief.robot_cov.copy()
    joint = None if belief.joint_cov is None else belief.joint_cov.copy()
    for i, nu in zip(robots, innovation, strict=True):
        block = slice(2 * i, 2 * i + 2)
        robot_cov[block, block] += np.outer(nu, nu)
        if joint is not None:
            joint[block, block] += np.outer(nu, nu)
    return Belief(belief.robot_mean, robot_cov, belief.target_mean, belief.target_cov, joint)
