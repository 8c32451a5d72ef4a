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
    (2N x 2N, 2N) and of every target (M, d, d), (M, d) of its belief, the weight each
    robot's novel information has in them (robot -> w), and which robots and targets its
    belief holds (with ``team.horizon``, the ones near it)."""

    prior_robots: np.ndarray
    prior_robots_vector: np.ndarray
    novel_robots: np.ndarray
    novel_robots_vector: np.ndarray
    prior_targets: np.ndarray
    prior_targets_vector: np.ndarray
    novel_targets: np.ndarray
    novel_targets_vector: np.ndarray
    weights: dict[int, float]
    robots: tuple[int, ...] = ()  # the robots of the robot block, in state order
    targets: tuple[int, ...] = ()  # the targets, in state order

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


def local_state(
    robot: int, predicted: Belief, posterior: Belief, robots=(), targets=()
) -> InformationState:
    """The state a robot starts its rounds with: the predicted belief's information and
    what its own update added to it (over the robots and targets its belief holds)."""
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
        tuple(robots),
        tuple(targets),
    )


def _schur(omega: np.ndarray, vector: np.ndarray, keep: np.ndarray, drop: np.ndarray):
    """The information pair of the marginal over the rows ``keep`` of a joint pair: the
    Schur complement Omega_kk - Omega_kd Omega_dd^+ Omega_dk (and the vector likewise).
    For a prior pair it is the marginal's exact information; for a novel pair, what the
    readings say of ``keep`` with ``drop`` unknown, never more than they say jointly
    (pseudo-inverse: readings need not inform every dropped row)."""
    if drop.size == 0:
        return omega[np.ix_(keep, keep)], vector[keep]
    # Pseudo-inverse with a cut relative to the whole matrix: a dropped robot the
    # readings hardly inform has a block of rounding noise, which must count as zero.
    values, vectors = np.linalg.eigh(omega[np.ix_(drop, drop)])
    informed = values > 1e-9 * np.abs(omega).max()
    solve = (vectors[:, informed] / values[informed]) @ vectors[:, informed].T
    cross = omega[np.ix_(keep, drop)]
    marginal = omega[np.ix_(keep, keep)] - cross @ solve @ cross.T
    return 0.5 * (marginal + marginal.T), vector[keep] - cross @ solve @ vector[drop]


def align(state: InformationState, robots, targets) -> tuple[InformationState, np.ndarray]:
    """A neighbour's state on this robot's robots and targets: its robot block
    marginalised to the robots both hold and padded with zero information for the ones it
    lacks (an estimate that says nothing of them: covariance intersection stays
    consistent); its targets where it holds them, zero elsewhere. Also which of
    ``targets`` it holds (bool)."""
    if state.robots == tuple(robots) and state.targets == tuple(targets):
        return state, np.ones(len(targets), dtype=bool)
    theirs = {r: k for k, r in enumerate(state.robots)}
    common = [r for r in robots if r in theirs]
    keep = _rows([theirs[r] for r in common])
    drop = np.setdiff1d(np.arange(2 * len(state.robots)), keep)
    into = _rows([list(robots).index(r) for r in common])
    out = {}
    for name in ("prior_robots", "novel_robots"):
        marginal, vector = _schur(
            getattr(state, name), getattr(state, name + "_vector"), keep, drop
        )
        full = np.zeros((2 * len(robots), 2 * len(robots)))
        full[np.ix_(into, into)] = marginal
        full_vector = np.zeros(2 * len(robots))
        full_vector[into] = vector
        out[name], out[name + "_vector"] = full, full_vector
    their_targets = {t: k for k, t in enumerate(state.targets)}
    holds = np.array([t in their_targets for t in targets])
    take = [their_targets[t] for t in targets if t in their_targets]
    for name in ("prior_targets", "prior_targets_vector", "novel_targets", "novel_targets_vector"):
        value = getattr(state, name)
        full = np.zeros((len(targets), *value.shape[1:]))
        full[holds] = value[take]
        out[name] = full
    return InformationState(
        **out, weights=state.weights, robots=tuple(robots), targets=tuple(targets)
    ), holds


def _rows(ids) -> np.ndarray:
    return np.array([[2 * i, 2 * i + 1] for i in ids], dtype=int).reshape(-1)


def _replace_marginal(own, sources, w, common, priors):
    """The robot block's prior when the neighbours hold other robots (``team.horizon``):
    covariance intersection of every source's marginal over the robots all of them hold
    (``common``), put into this robot's joint belief in place of its own marginal, its
    conditional of the other robots given those kept (Gaussian marginal replacement: x_R
    += K (x'_C - x_C), P_RR -= K (P_CC - P'_CC) K^T, P_RC = K P'_CC with K = P_RC
    P_CC^-1). Robots some neighbour lacks are then never averaged with nothing (which
    would shrink their information every round)."""
    if not common:
        return own.prior_robots, own.prior_robots_vector
    pairs = []
    for source in sources:
        index = {r: k for k, r in enumerate(source.robots)}
        keep = _rows([index[r] for r in common])
        drop = np.setdiff1d(np.arange(2 * len(source.robots)), keep)
        pairs.append(_schur(source.prior_robots, source.prior_robots_vector, keep, drop))
    weight = np.asarray(w, dtype=float)
    if priors == "information":
        weight = weight * np.array([np.trace(omega) for omega, _ in pairs])
    weight = weight / weight.sum()
    fused = sum(wk * omega for wk, (omega, _) in zip(weight, pairs, strict=True))
    fused_vector = sum(wk * q for wk, (_, q) in zip(weight, pairs, strict=True))
    cov = np.linalg.inv(own.prior_robots)
    mean = cov @ own.prior_robots_vector
    index = {r: k for k, r in enumerate(own.robots)}
    c = _rows([index[r] for r in common])
    rest = np.setdiff1d(np.arange(cov.shape[0]), c)
    P_cc = cov[np.ix_(c, c)]
    P_new = np.linalg.inv(fused)
    P_new = 0.5 * (P_new + P_new.T)
    x_new = P_new @ fused_vector
    gain = np.linalg.solve(P_cc, cov[np.ix_(c, rest)]).T  # K = P_rc P_cc^-1
    out_mean = mean.copy()
    out_mean[c] = x_new
    out_mean[rest] = mean[rest] + gain @ (x_new - mean[c])
    out = cov.copy()
    out[np.ix_(c, c)] = P_new
    out[np.ix_(rest, c)] = gain @ P_new
    out[np.ix_(c, rest)] = (gain @ P_new).T
    out[np.ix_(rest, rest)] = cov[np.ix_(rest, rest)] - gain @ (P_cc - P_new) @ gain.T
    omega, vector = information(0.5 * (out + out.T), out_mean)
    return omega, vector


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
    aligned = [align(s, own.robots, own.targets) for s, _ in received]
    states = [own] + [s for s, _ in aligned]
    holds = np.stack([np.ones(len(own.targets), dtype=bool)] + [h for _, h in aligned])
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
    # A target's prior is averaged over the robots that hold it (weights renormalised: a
    # convex combination still); the novel pairs keep the plain weights, so that the
    # weights below still bound how often a reading is counted.
    targets = targets * holds
    targets = targets / targets.sum(axis=0)
    if all(s.robots == own.robots for s, _ in received):
        for name in ("prior_robots", "prior_robots_vector"):
            stack = np.stack([getattr(s, name) for s in states])
            arrays[name] = np.tensordot(robots, stack, axes=1)
    else:
        common = [r for r in own.robots if all(r in s.robots for s, _ in received)]
        sources = [own] + [s for s, _ in received]
        arrays["prior_robots"], arrays["prior_robots_vector"] = _replace_marginal(
            own, sources, w, common, priors
        )
    for name in ("prior_targets", "prior_targets_vector"):
        stack = np.stack([getattr(s, name) for s in states])  # (K, M, ...)
        arrays[name] = np.einsum("km,km...->m...", targets, stack)
    weights: dict[int, float] = {}
    for wk, s in zip(w, states, strict=True):
        for robot, value in s.weights.items():
            weights[robot] = weights.get(robot, 0.0) + wk * value
    return InformationState(**arrays, weights=weights, robots=own.robots, targets=own.targets)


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
