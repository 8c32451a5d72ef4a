r"""Consensus on information between neighbours (``team.estimation: consensus``, reference
7.4): the team's belief without relaying anyone's packets.

Each robot updates its own belief with its own readings only, then L
(``team.consensus_rounds``) times averages information pairs with the robots its radio
hears. The form is the hybrid of Battistelli, Chisci, Mugnai, Farina and Graziano,
"Consensus-based linear and nonlinear filtering", IEEE Trans. Automatic Control 60(5),
2015 (their HCMCI), on the decoupled belief of reference 2.3 (the robot block, and every
target on its own):

- prior information (Omega-, q-) = (P-^-1, P-^-1 x-) of the predicted belief, and novel
  information (dOmega, dq) = the local posterior's pair minus the prior's (for a linear
  update exactly sum H^T R^-1 H and sum H^T R^-1 z of the robot's own readings);
- a consensus round replaces every pair by the weighted average over the robot and its
  neighbours with Metropolis weights (for the priors, by default, scaled by information;
  see :func:`average`), pi_ij = 1 / (1 + max(d_i, d_j)) for a neighbour j,
  pi_ii = 1 - sum_j pi_ij (Xiao, Boyd and Lall, "A scheme for robust distributed sensor
  fusion based on average consensus", IPSN 2005); d is the number of robots heard;
- after L rounds Omega = Omega-_L + omega dOmega_L (and q likewise).

Averaging the priors is covariance intersection (the Kullback-Leibler average of
Gaussians, Battistelli and Chisci, "Kullback-Leibler average, consensus on probability
densities, and distributed state estimation with guaranteed stability", Automatica 50(3),
2014): consistent whatever the unknown correlations between the robots' beliefs, so
nothing is counted twice. The novel informations are independent between robots (each
reading's noise is its own); after L rounds robot i holds sum_j w_ij dOmega_j with w =
the i-th row of the weight matrix to the power L. HCMCI multiplies by a fixed omega (N
recovers the centralized filter as L grows, but overcounts for small L); here omega =
1 / max_j w_ij, carried by running the same consensus on the weights (a few numbers per
robot within L hops): no reading is counted more than once and the most weighted exactly
once, so the fused belief stays consistent for every L.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safetrack.estimation.belief import Belief


@dataclass(frozen=True)
class InformationState:
    """One robot's consensus state: prior and novel information pairs of the robot block
    (2N x 2N, 2N) and of every target (M, d, d), (M, d), and the weight each robot's novel
    information has in them (robot -> w)."""

    prior_robots: np.ndarray
    prior_robots_vector: np.ndarray
    novel_robots: np.ndarray
    novel_robots_vector: np.ndarray
    prior_targets: np.ndarray
    prior_targets_vector: np.ndarray
    novel_targets: np.ndarray
    novel_targets_vector: np.ndarray
    weights: dict[int, float]

    ARRAYS = (
        "prior_robots",
        "prior_robots_vector",
        "novel_robots",
        "novel_robots_vector",
        "prior_targets",
        "prior_targets_vector",
        "novel_targets",
        "novel_targets_vector",
    )


NOVEL = ("novel_robots", "novel_robots_vector", "novel_targets", "novel_targets_vector")


def information(cov: np.ndarray, mean: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(Omega, q) = (P^-1, P^-1 x) of one covariance (d, d) or a stack (K, d, d)."""
    omega = np.linalg.inv(cov)
    omega = 0.5 * (omega + np.swapaxes(omega, -1, -2))
    return omega, np.einsum("...ij,...j->...i", omega, mean)


def local_state(robot: int, predicted: Belief, posterior: Belief) -> InformationState:
    """The state a robot starts its rounds with: the predicted belief's information and
    what its own update added to it."""
    prior_r, prior_rv = information(predicted.robot_cov, predicted.robot_mean.ravel())
    post_r, post_rv = information(posterior.robot_cov, posterior.robot_mean.ravel())
    prior_t, prior_tv = information(predicted.target_cov, predicted.target_mean)
    post_t, post_tv = information(posterior.target_cov, posterior.target_mean)
    return InformationState(
        prior_r,
        prior_rv,
        post_r - prior_r,
        post_rv - prior_rv,
        prior_t,
        prior_tv,
        post_t - prior_t,
        post_tv - prior_tv,
        {robot: 1.0},
    )


def metropolis(degree: int, neighbour_degrees: list[int]) -> tuple[float, list[float]]:
    """Metropolis weights of a robot that heard ``degree`` robots with those degrees: its
    own weight and each neighbour's (a convex combination for any degrees, so a lost
    message never breaks consistency)."""
    others = [1.0 / (1 + max(degree, d)) for d in neighbour_degrees]
    return 1.0 - sum(others), others


def average(
    own: InformationState,
    received: list[tuple[InformationState, int]],
    degree: int,
    priors: str = "information",
) -> InformationState:
    """One consensus round: the weighted average of the robot's state and its neighbours'
    (``received``: each state with the degree its sender reported). The novel pairs and
    the weights take the Metropolis weights; the prior pairs (``priors``) those, or
    ``"information"``: those scaled by each pair's information, tr(Omega-), and
    normalised, per target and once for the robot block. Any convex weights keep
    covariance intersection consistent; scaling by information keeps a well-informed
    robot's prior from being averaged away by neighbours that know less (on
    team-n20m20-range with L = 1 it halves the target traces:
    `safetrack bench --sections team-scale`)."""
    if not received:
        return own
    w_self, w_others = metropolis(degree, [d for _, d in received])
    states = [own] + [s for s, _ in received]
    w = np.array([w_self, *w_others])
    arrays = {
        name: np.tensordot(w, np.stack([getattr(s, name) for s in states]), axes=1)
        for name in NOVEL
    }
    if priors == "information":
        # Robot block: one weight per state; targets: one per state and target.
        robots = w * np.array([np.trace(s.prior_robots) for s in states])
        targets = w[:, None] * np.stack([np.einsum("mii->m", s.prior_targets) for s in states])
        robots, targets = robots / robots.sum(), targets / targets.sum(axis=0)
    else:
        robots, targets = w, np.repeat(w[:, None], own.prior_targets.shape[0], axis=1)
    for name, weight in (("prior_robots", robots), ("prior_robots_vector", robots)):
        arrays[name] = np.tensordot(weight, np.stack([getattr(s, name) for s in states]), axes=1)
    for name in ("prior_targets", "prior_targets_vector"):
        stack = np.stack([getattr(s, name) for s in states])  # (K, M, ...)
        arrays[name] = np.einsum("km,km...->m...", targets, stack)
    weights: dict[int, float] = {}
    for wk, s in zip(w, states, strict=True):
        for robot, value in s.weights.items():
            weights[robot] = weights.get(robot, 0.0) + wk * value
    return InformationState(**arrays, weights=weights)


def fused_belief(state: InformationState) -> Belief:
    """The belief after the rounds: Omega = Omega-_L + omega dOmega_L with omega = 1 /
    max_j w_ij (no robot's readings counted more than once)."""
    omega = 1.0 / max(state.weights.values())
    robots = state.prior_robots + omega * state.novel_robots
    robots_vector = state.prior_robots_vector + omega * state.novel_robots_vector
    targets = state.prior_targets + omega * state.novel_targets
    targets_vector = state.prior_targets_vector + omega * state.novel_targets_vector
    robot_cov = np.linalg.inv(robots)
    robot_cov = 0.5 * (robot_cov + robot_cov.T)
    target_cov = np.linalg.inv(targets)
    target_cov = 0.5 * (target_cov + np.swapaxes(target_cov, -1, -2))
    return Belief(
        (robot_cov @ robots_vector).reshape(-1, 2),
        robot_cov,
        np.einsum("mij,mj->mi", target_cov, targets_vector),
        target_cov,
    )
