"""``team.horizon`` (reference 7.4): the robots and targets a robot's belief holds.

A robot keeps in its belief only the robots and targets within the horizon of its own
estimate (and known to within it). Bodies it holds that are farther are marginalised out
(rows and columns dropped); bodies a neighbour holds within the horizon (by the
neighbour's estimate) that it lacks are added with the first such neighbour's prior
marginal, uncorrelated with the rest of its belief (it knows nothing of the correlation;
the next rounds' averages then relate them).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from safetrack.estimation.belief import Belief
from safetrack.team.messages import Consensus

# body id -> (mean, covariance) of a body added from a neighbour's record
Added = dict[int, tuple[np.ndarray, np.ndarray]]


def near(means: np.ndarray, covs: np.ndarray, me: np.ndarray, horizon: float) -> np.ndarray:
    """Which bodies (means (K, >= 2), covariances (K, >= 2, >= 2)) are within the horizon
    of ``me``, and known to within it: a body whose position variance exceeds horizon^2
    (an unobserved target at its prior) is not known to be near at all."""
    gap = means[:, :2] - me
    within = np.einsum("ki,ki->k", gap, gap) <= horizon**2
    return within & (covs[:, 0, 0] + covs[:, 1, 1] <= horizon**2)


def robot_blocks(cov: np.ndarray) -> np.ndarray:
    """The (R, 2, 2) diagonal blocks of a robot block (2R, 2R)."""
    n = cov.shape[0] // 2
    return cov.reshape(n, 2, n, 2)[np.arange(n), :, np.arange(n)]


def rehorizon(
    belief: Belief,
    position: int,
    members: Sequence[int],
    targets: Sequence[int],
    gone: set[int],
    heard: list[Consensus],
    horizon: float,
) -> tuple[list[int], list[int], Belief] | None:
    """The robots, targets and belief a robot at state position ``position`` holds next,
    from its ``belief`` over ``members`` and ``targets`` and the records ``heard`` (they
    hold the neighbours' prior pairs); None when nothing changes. Robots in ``gone`` (lost
    to membership) are never added back."""
    me = belief.robot_mean[position]
    close = near(belief.robot_mean, robot_blocks(belief.robot_cov), me, horizon)
    close[position] = True
    keep = np.flatnonzero(close).tolist()
    keep_targets = np.flatnonzero(near(belief.target_mean, belief.target_cov, me, horizon)).tolist()
    added, added_targets = _lacking(me, members, targets, gone, heard, horizon)
    if (
        len(keep) == len(members)
        and len(keep_targets) == len(targets)
        and not added
        and not added_targets
    ):
        return None
    new_members = sorted([members[k] for k in keep] + list(added))
    new_targets = sorted([targets[k] for k in keep_targets] + list(added_targets))
    robot_mean, robot_cov = _robot_block(belief, members, new_members, added)
    target_mean, target_cov = _target_block(belief, targets, new_targets, added_targets)
    return new_members, new_targets, Belief(robot_mean, robot_cov, target_mean, target_cov)


def _lacking(
    me: np.ndarray,
    members: Sequence[int],
    targets: Sequence[int],
    gone: set[int],
    heard: list[Consensus],
    horizon: float,
) -> tuple[Added, Added]:
    """The robots and targets the neighbours hold within the horizon that this robot
    lacks, each with the first such neighbour's marginal (in origin order)."""
    added: Added = {}
    added_targets: Added = {}
    for record in sorted(heard, key=lambda r: r.origin):
        lacking = set(record.members) - set(members) - gone - set(added)
        if lacking:  # the neighbour's belief in moments (only when it is needed)
            cov = np.linalg.inv(record.prior_robots)
            mean = (cov @ record.prior_robots_vector).reshape(-1, 2)
            blocks = robot_blocks(cov)
            close = near(mean, blocks, me, horizon)
            for k, r in enumerate(record.members):
                if r in lacking and close[k]:
                    added[r] = (mean[k], blocks[k])
        held = set(targets) | set(added_targets)
        lacking_targets = [k for k, t in enumerate(record.targets) if t not in held]
        if lacking_targets:  # (one batched inverse)
            t_covs = np.linalg.inv(record.prior_targets[lacking_targets])
            vectors = record.prior_targets_vector[lacking_targets]
            t_means = np.array([c @ v for c, v in zip(t_covs, vectors, strict=True)])
            for j in np.flatnonzero(near(t_means, t_covs, me, horizon)):
                added_targets[record.targets[lacking_targets[j]]] = (t_means[j], t_covs[j])
    return added, added_targets


def _robot_block(
    belief: Belief, members: Sequence[int], new_members: list[int], added: Added
) -> tuple[np.ndarray, np.ndarray]:
    """The robot block over ``new_members``: the kept robots' rows and columns of
    ``belief``, the added ones' marginals on the diagonal."""
    old = {r: k for k, r in enumerate(members)}
    n = len(new_members)
    robot_mean, robot_cov = np.zeros((n, 2)), np.zeros((2 * n, 2 * n))
    kept = [k for k, r in enumerate(new_members) if r in old]
    source = np.array(
        [[2 * old[new_members[k]], 2 * old[new_members[k]] + 1] for k in kept]
    ).ravel()
    into = np.array([[2 * k, 2 * k + 1] for k in kept]).ravel()
    robot_mean[kept] = belief.robot_mean[[old[new_members[k]] for k in kept]]
    robot_cov[np.ix_(into, into)] = belief.robot_cov[np.ix_(source, source)]
    for k, r in enumerate(new_members):
        if r in added:
            robot_mean[k] = added[r][0]
            robot_cov[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] = added[r][1]
    return robot_mean, robot_cov


def _target_block(
    belief: Belief, targets: Sequence[int], new_targets: list[int], added: Added
) -> tuple[np.ndarray, np.ndarray]:
    """The targets ``new_targets``: the kept ones' of ``belief``, the added ones'."""
    old = {t: k for k, t in enumerate(targets)}
    d = belief.target_mean.shape[1]
    target_mean = np.zeros((len(new_targets), d))
    target_cov = np.zeros((len(new_targets), d, d))
    for k, t in enumerate(new_targets):
        if t in old:
            target_mean[k], target_cov[k] = belief.target_mean[old[t]], belief.target_cov[old[t]]
        else:
            target_mean[k], target_cov[k] = added[t]
    return target_mean, target_cov
