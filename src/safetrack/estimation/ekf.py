r"""The paper's decoupled EKF (its sections IV-C and IV-D; reference 2.3).

Two filters share one step:

- **Robots**: state :math:`(p_1, \dots, p_N)` with a full :math:`2N \times 2N` covariance,
  updated with every GPS fix and every ordered pair's robot-robot measurement.
- **Targets**: each target on its own (the targets stay mutually independent), updated
  with every robot's measurement of it, linearised at the robots' *posterior* means of the
  same step and treating those positions as known (the paper drops the robot-error term
  of its measurement error, ``eq:measurement_error``).

Every update is in Joseph form, :math:`P^+ = (I - KH) P (I - KH)^T + K R K^T`, which stays
symmetric positive semi-definite under rounding where the short form :math:`(I - KH) P`
does not. The nonlinear updates are *iterated* (Gauss-Newton on the MAP estimate): the
measurement is re-linearised at the running posterior mean,

.. math:: x_{k+1} = \bar x + K_k \big(z - h(x_k) - H_k (\bar x - x_k)\big),

each Gauss-Newton step damped so that every step taken lowers the MAP cost, so that a
first update from a very poor prior (P_T0 = 1000 I) does not diverge and one near a robot
does not cycle; one iteration is the ordinary EKF.

The measurements of one update are mutually independent, so their information adds up:
each update sums it (for the robot team pair by pair, as a block Laplacian, never
stacking the 2N^2 rows) and applies it as one Joseph-form update with a compressed
pseudo-measurement of the state's size that carries exactly that information
(:func:`compressed`). With a fixed linearisation point this equals the update with every
original row.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from safetrack.estimation.belief import Belief
from safetrack.models import SystemModel
from safetrack.models.measurements import Measurements

# A step shorter than this many posterior standard deviations (Mahalanobis) is
# statistically nothing: it is not taken, and a row whose Gauss-Newton step is that short
# has converged.
_ITERATION_TOLERANCE = 1e-2
# A damped step shorter than this many posterior standard deviations is not taken either:
# where only so short a part of the Gauss-Newton step lowers the MAP cost, the
# linearisation misleads there, and following it the iterates would creep until the cap.
_DAMPED_STEP = 0.1
# A step is taken outright when it lowers the MAP cost by at least this share of what the
# linearised cost predicts. A full step that lowers it by less has overshot: taken, the
# iterates zigzag across the optimum and converge linearly, slowly enough to meet the
# iteration cap; a shorter one lands near the optimum.
_SUFFICIENT_DECREASE = 0.25
# The damping tries alpha = 1, 1/2, ..., 2^-_HALVINGS (those at least _DAMPED_STEP long).
_HALVINGS = 10
# Within this many posterior standard deviations, a row whose full Gauss-Newton steps no
# longer halve has stalled: with a robot almost on a target the softened Jacobian's
# Gauss-Newton map contracts slowly there.
_STALL_STEP = 1.0


def symmetrize(P: np.ndarray) -> np.ndarray:
    return 0.5 * (P + np.swapaxes(P, -1, -2))


def joseph_update(
    x: np.ndarray, P: np.ndarray, innovation: np.ndarray, H: np.ndarray, R_var: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Kalman update in Joseph form, batched over a leading dimension B.

    x: (B, n), P: (B, n, n), innovation: (B, m), H: (B, m, n), R_var: (B, m) the diagonal
    of R. A row with H = 0 and innovation = 0 contributes nothing (its gain is zero), which
    is how absent measurements are masked.
    """
    HP = H @ P  # (B, m, n)
    S = HP @ np.swapaxes(H, -1, -2)
    S[..., np.arange(S.shape[-1]), np.arange(S.shape[-1])] += R_var
    K = np.swapaxes(np.linalg.solve(S, HP), -1, -2)  # (B, n, m); S symmetric
    x_new = x + np.einsum("bnm,bm->bn", K, innovation)
    IKH = np.eye(P.shape[-1]) - K @ H
    P_new = IKH @ P @ np.swapaxes(IKH, -1, -2) + (K * R_var[:, None, :]) @ np.swapaxes(K, -1, -2)
    return x_new, symmetrize(P_new)


def predicted_robot_cov(robot_cov: np.ndarray, model: SystemModel) -> np.ndarray:
    """The robots' covariance (2N, 2N) after a step of p + u, whatever u: the covariance of
    the positions the step's input leads to, which the safety filter's margins are for."""
    return robot_cov + model.robot_process_var * np.eye(robot_cov.shape[0])


def predict(belief: Belief, u: np.ndarray, model: SystemModel) -> Belief:
    """Prior of the next step: robots move by u (N, 2), targets by their motion model."""
    target_mean, target_cov = model.target_motion.predict(belief.target_mean, belief.target_cov)
    return Belief(
        robot_mean=belief.robot_mean + u,
        robot_cov=predicted_robot_cov(belief.robot_cov, model),
        target_mean=target_mean,
        target_cov=symmetrize(target_cov),
    )


def iterated_update(
    prior_x: np.ndarray,
    prior_P: np.ndarray,
    measure: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]],
    residual: Callable[[np.ndarray, np.ndarray], np.ndarray],
    iterations: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Iterated, damped Kalman update, batched over a leading dimension B.

    prior_x: (B, n), prior_P: (B, n, n). ``measure(x, rows)`` returns, for the batch rows
    ``rows`` (indices into B) at states x (len(rows), n), the information of their
    measurements linearised at x, Lambda = H^T R^-1 H (., n, n) and eta = H^T R^-1 r
    (., n) with r = z - h(x) (angles wrapped), and the whitened residuals r / sigma
    (., m); ``residual(x, rows)`` returns only the last, for the MAP cost. Each update is
    one Joseph-form update with the compressed pseudo-measurement of :func:`compressed`.
    With ``iterations`` = 1 this is the EKF. With more, each Gauss-Newton step is damped
    (see :func:`_damped`) so that every step taken lowers the MAP cost
    |x - prior_x|^2_{P^-1} + |whitened residual|^2; each row stops once it has converged
    or stalled, and later iterations compute only the rows still going.
    """
    rows = np.arange(prior_x.shape[0])
    x_lin = prior_x
    prior_information = np.linalg.inv(prior_P) if iterations > 1 else None
    previous = np.full(rows.size, np.inf)
    cost_lin = None  # the MAP cost at x_lin, once known
    x_out, P_out = prior_x.copy(), prior_P.copy()
    for _ in range(iterations):
        x0, P0 = prior_x[rows], prior_P[rows]
        Lambda, eta, whitened = measure(x_lin, rows)
        # Linearised at x_lin, the innovation at the prior is r - H (x0 - x_lin).
        y, H = compressed(Lambda, eta - np.einsum("bmn,bn->bm", Lambda, x0 - x_lin))
        x, P = joseph_update(x0, P0, y, H, np.ones_like(y))
        if prior_information is None:
            return x, P
        step = x - x_lin
        mahalanobis2 = np.einsum("bi,bi->b", step, np.linalg.solve(P, step[..., None])[..., 0])
        alpha, cost_lin = _damped(
            x_lin,
            np.sum(whitened * whitened, -1) if cost_lin is None else cost_lin,
            x_lin - x0,
            step,
            mahalanobis2,
            prior_information[rows],
            lambda x, idx, rows=rows: residual(x, rows[idx]),
        )
        x = x_lin + alpha[:, None] * step
        x_out[rows], P_out[rows] = x, P
        # A row stops when it has converged (alpha = 0: its step is negligible or no tried
        # part of it lowers the cost), or when, within _STALL_STEP, its full steps no longer
        # halve; the update it stops with is still better linearised than the one-pass
        # EKF's. Halving is measured from a step taken in full only: after a damped one
        # comes the rest.
        stalled = (mahalanobis2 <= _STALL_STEP**2) & (mahalanobis2 >= 0.25 * previous)
        going = (alpha > 0) & ~stalled
        if not going.any():
            break
        full = np.where(alpha == 1.0, mahalanobis2, np.inf)
        rows, x_lin, previous, cost_lin = rows[going], x[going], full[going], cost_lin[going]
    return x_out, P_out


def _damped(x, cost, offset, step, mahalanobis2, prior_information, residual):
    """The step length alpha per batch row and the MAP cost there. At x (``cost``, and
    ``offset`` = x - prior), of the trials alpha = 1 (if the step is at least
    ``_ITERATION_TOLERANCE`` long), 1/2, ..., 2^-``_HALVINGS`` (those at least
    ``_DAMPED_STEP`` long), the first whose x + alpha * step lowers the cost by
    ``_SUFFICIENT_DECREASE`` of what the linearised cost predicts ((2 alpha - alpha^2)
    times the step's squared Mahalanobis length ``mahalanobis2``); where none does, the
    one that lowers it most; 0 where none lowers it. The Gauss-Newton fixed point is not
    the minimum of the cost (the Jacobian is softened and leaves out how the noise varies
    with the distance): near it even a short full step can go uphill. ``residual(x, idx)``
    gives the whitened residuals of the batch rows idx at x; only rows still searching
    are evaluated."""
    # The prior term along the step: |offset + alpha step|^2_{P^-1} = a + alpha (b + alpha c).
    weighted = (prior_information @ step[..., None])[..., 0]
    a = np.sum(offset * (prior_information @ offset[..., None])[..., 0], -1)
    b, c = 2.0 * np.sum(offset * weighted, -1), np.sum(step * weighted, -1)
    alpha, best = np.zeros(step.shape[0]), cost.copy()
    search = np.flatnonzero(mahalanobis2 >= _ITERATION_TOLERANCE**2)
    trial = 1.0
    for _ in range(_HALVINGS + 1):
        if search.size == 0:
            break
        w = residual(x[search] + trial * step[search], search)
        trial_cost = a[search] + trial * (b[search] + trial * c[search]) + np.sum(w * w, -1)
        predicted = (2.0 - trial) * trial * mahalanobis2[search]
        enough = cost[search] - trial_cost >= _SUFFICIENT_DECREASE * predicted
        taken = enough | (trial_cost < best[search])
        alpha[search[taken]], best[search[taken]] = trial, trial_cost[taken]
        trial *= 0.5
        search = search[~enough & (trial**2 * mahalanobis2[search] >= _DAMPED_STEP**2)]
    return alpha, best


def compressed(Lambda: np.ndarray, eta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A pseudo-measurement (y, H) with unit noise carrying exactly the information
    Lambda = H_z^T R^-1 H_z (B, n, n) and eta = H_z^T R^-1 r (B, n) of a set of linearised
    measurements: H^T H = Lambda and H^T y = eta. A Kalman update with (y, H, I) equals
    the update with every original row (both have posterior information P^-1 + Lambda and
    the same mean), at the size of the state instead of the number of rows. Directions
    without information become zero rows, which the Joseph update ignores.

    A single update (B = 1) whose information touches only some rows (one robot's own
    readings, under consensus: itself and the robots it measured) is decomposed on those
    rows alone, and H has only their rows: the same information, at the size of what was
    measured."""
    if Lambda.shape[0] == 1:
        support = np.flatnonzero(np.any(Lambda[0] != 0.0, axis=1))
        if support.size == 0:  # no information: one zero row, which changes nothing
            return np.zeros((1, 1)), np.zeros((1, 1, Lambda.shape[-1]))
        if support.size < Lambda.shape[-1]:
            y, h = compressed(Lambda[:, support[:, None], support], eta[:, support])
            H = np.zeros((1, support.size, Lambda.shape[-1]))
            H[:, :, support] = h
            return y, H
    D, V = np.linalg.eigh(Lambda)
    keep = D > 1e-12 * np.maximum(D.max(axis=-1, keepdims=True), 1e-300)
    root = np.sqrt(np.where(keep, D, 1.0))
    H = np.swapaxes(V, -1, -2) * np.where(keep, root, 0.0)[..., None]  # rows sqrt(D_k) v_k^T
    y = np.where(keep, np.einsum("bnk,bn->bk", V, eta) / root, 0.0)
    return y, H


def robot_terms(
    positions: np.ndarray, z: Measurements, model: SystemModel
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The GPS and robot-pair measurements linearised at robot positions (N, 2):
    information Lambda (2N, 2N), eta (2N,) and the whitened residuals. Each ordered pair
    (i observes j) has H = J (E_j - E_i); the pairs' information sums to a block
    Laplacian, so the 2N^2 stacked rows are never formed."""
    n = positions.shape[0]
    sensor = model.robot_sensor
    gps_valid = z.gps_valid.astype(float)[:, None]  # (N, 1)
    valid = z.robots_valid[..., None]  # (N, N, 1)
    delta = positions[None, :, :] - positions[:, None, :]  # (N, N, 2): j - i
    var = np.where(valid, sensor.noise_variances(delta), 1.0)  # (N, N, m)
    r = np.where(valid, sensor.residual(z.robots, sensor.h(delta)), 0.0)
    J = sensor.jacobian(delta) * valid[..., None]  # (N, N, m, 2) d h_ij / d p_j
    info = np.swapaxes(J / var[..., None], -1, -2) @ J  # (N, N, 2, 2): J^T R^-1 J
    grad = np.einsum("ijma,ijm->ija", J, r / var)  # (N, N, 2)
    W = info + np.swapaxes(info, 0, 1)  # pairs (i, j) and (j, i) together
    idx = np.arange(n)
    blocks = -W
    blocks[idx, idx] = W.sum(axis=1)
    blocks[idx, idx] += np.eye(2) * (gps_valid / model.gps_var)[:, :, None]
    Lambda = blocks.transpose(0, 2, 1, 3).reshape(2 * n, 2 * n)
    # (E_j - E_i)^T J^T R^-1 r: +grad on the observed robot j, -grad on the observer i.
    eta = grad.sum(axis=0) - grad.sum(axis=1) + gps_valid * (z.gps - positions) / model.gps_var
    w_gps = gps_valid * (z.gps - positions) / np.sqrt(model.gps_var)
    whitened = np.concatenate([w_gps.ravel(), (r / np.sqrt(var)).ravel()])
    return Lambda, eta.reshape(-1), whitened


def _target_residuals(target_positions, robot_positions, z, model, targets):
    """Per robot-target pair: the validity mask (M, N, 1), the offsets (M, N, 2), the
    noise variances and the residuals (M, N, m) (see :func:`target_terms`)."""
    sensor = model.target_sensor
    valid, measured = z.targets_valid, z.targets  # (N, M_all), (N, M_all, m)
    if targets is not None:
        valid, measured = valid[:, targets], measured[:, targets]
    valid = valid.T[..., None]  # (M, N, 1)
    delta = target_positions[:, None, :] - robot_positions[None, :, :]  # (M, N, 2)
    var = np.where(valid, sensor.noise_variances(delta), 1.0)
    r = np.where(valid, sensor.residual(np.swapaxes(measured, 0, 1), sensor.h(delta)), 0.0)
    return valid, delta, var, r


def _whitened(J, var, r, observer_cov, scale):
    """Whitened Jacobians (M, N, m, 2) and residuals (M, N, m) of the robot-target
    readings: L^-1 J and L^-1 r with L L^T = R + c_t J P_i J^T, the reading's noise plus its
    observer's position uncertainty (dh/dp_observer = -J; ``observer_cov`` (N, 2, 2), the
    robots' position covariances, taken as independent of the target), times ``scale``
    c_t (M,) (:func:`_observer_scale`)."""
    observer = J @ observer_cov[None] @ np.swapaxes(J, -1, -2)
    noise = var[..., :, None] * np.eye(var.shape[-1]) + scale[:, None, None, None] * observer
    root = np.linalg.cholesky(noise)
    return np.linalg.solve(root, J), np.linalg.solve(root, r[..., None])[..., 0]


def _observer_scale(valid: np.ndarray, model: SystemModel, readers) -> np.ndarray:
    """(M,) the factor c_t of target t's observer terms: 1, the robots' position errors
    taken as independent; with ``model.observer_correlation: bounded`` the number of
    robots that read the target this step (``readers`` (M,), or those that read it in z,
    ``valid`` (M, N, 1)). Whatever the errors' correlation, their stacked covariance
    [J_k P_kl J_l^T] is at most q blockdiag(J_k P_kk J_k^T) for q readers (Cauchy-Schwarz:
    |sum_k a_k|^2 <= q sum_k |a_k|^2; the bound of covariance intersection with equal
    weights 1/q, Julier and Uhlmann, ACC 1997), so each reading's own noise
    R + q J P_kk J^T keeps the update consistent with correlated robot errors."""
    if model.config.observer_correlation != "bounded":
        return np.ones(valid.shape[0])
    if readers is None:
        readers = valid[..., 0].sum(axis=1)
    return np.maximum(np.asarray(readers, dtype=float), 1.0)


def target_terms(
    target_positions: np.ndarray,
    robot_positions: np.ndarray,
    z: Measurements,
    model: SystemModel,
    targets: np.ndarray | None = None,
    observer_cov: np.ndarray | None = None,
    readers: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every robot's measurement of every target, linearised at target positions (M, 2)
    and robot positions (N, 2): per pair the information J^T R^-1 J (M, N, 2, 2) and
    J^T R^-1 r (M, N, 2) on the target's position (on the robot's they are the same and
    the negative), and the whitened residuals (M, N m). ``targets`` (M,) picks which of
    z's targets the M positions are (default: all, in order). With ``observer_cov`` (N,
    2, 2) each reading's noise is R + c_t J P_i J^T (``model.observer_uncertainty``; c_t
    of :func:`_observer_scale`, from ``readers`` (M,) when given)."""
    valid, delta, var, r = _target_residuals(target_positions, robot_positions, z, model, targets)
    J = model.target_sensor.jacobian(delta) * valid[..., None]  # (M, N, m, 2)
    if observer_cov is not None:
        scale = _observer_scale(valid, model, readers)
        Jw, rw = _whitened(J, var, r, observer_cov, scale)
        info = np.swapaxes(Jw, -1, -2) @ Jw
        grad = np.einsum("bkmi,bkm->bki", Jw, rw)
        return info, grad, rw.reshape(target_positions.shape[0], -1)
    info = np.swapaxes(J / var[..., None], -1, -2) @ J  # J^T R^-1 J
    grad = np.einsum("bkmi,bkm->bki", J, r / var)
    return info, grad, (r / np.sqrt(var)).reshape(target_positions.shape[0], -1)


def target_whitened_residuals(
    target_positions: np.ndarray,
    robot_positions: np.ndarray,
    z: Measurements,
    model: SystemModel,
    targets: np.ndarray | None = None,
    observer_cov: np.ndarray | None = None,
    readers: np.ndarray | None = None,
) -> np.ndarray:
    """The whitened residuals (M, N m) of :func:`target_terms` alone (for MAP costs)."""
    valid, delta, var, r = _target_residuals(target_positions, robot_positions, z, model, targets)
    if observer_cov is not None:
        J = model.target_sensor.jacobian(delta) * valid[..., None]
        scale = _observer_scale(valid, model, readers)
        whitened = _whitened(J, var, r, observer_cov, scale)[1]
        return whitened.reshape(target_positions.shape[0], -1)
    return (r / np.sqrt(var)).reshape(target_positions.shape[0], -1)


def update_robots(
    mean: np.ndarray, cov: np.ndarray, z: Measurements, model: SystemModel
) -> tuple[np.ndarray, np.ndarray]:
    """Robot-team update from GPS and every ordered pair's robot-robot measurement.

    mean: (N, 2), cov: (2N, 2N) prior; returns the posterior in the same shapes, by one
    compressed Joseph-form update of size 2N (:func:`robot_terms`, :func:`compressed`).
    """
    n = mean.shape[0]

    def measure(x, rows):
        Lambda, eta, whitened = robot_terms(x[0].reshape(n, 2), z, model)
        return Lambda[None], eta[None], whitened[None]

    def residual(x, rows):
        return robot_terms(x[0].reshape(n, 2), z, model)[2][None]

    iterations = 1 if model.robot_sensor.linear else model.ekf_iterations
    x, P = iterated_update(mean.reshape(1, -1), cov[None], measure, residual, iterations)
    return x[0].reshape(n, 2), P[0]


def target_information(
    mean: np.ndarray,
    robot_positions: np.ndarray,
    z: Measurements,
    model: SystemModel,
    targets: np.ndarray | None = None,
    observer_cov: np.ndarray | None = None,
    readers: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every target's readings linearised at its state mean (M, d): information Lambda
    (M, d, d) and eta = H^T R^-1 r (M, d), summed over the robots (the readings inform
    positions only: the p block), and the whitened residuals (see :func:`target_terms`)."""
    info, grad, whitened = target_terms(
        mean[:, :2], robot_positions, z, model, targets, observer_cov, readers
    )
    m, d = mean.shape
    Lambda = np.zeros((m, d, d))
    Lambda[:, :2, :2] = info.sum(axis=1)
    eta = np.zeros((m, d))
    eta[:, :2] = grad.sum(axis=1)
    return Lambda, eta, whitened


def measured(z: Measurements) -> tuple[np.ndarray, np.ndarray, Measurements]:
    """The targets someone measured, the robots that measured any, and the readings of
    that sub-team of those targets."""
    seen = np.flatnonzero(z.targets_valid.any(axis=0))
    observers = np.flatnonzero(z.targets_valid.any(axis=1))
    pairs = np.ix_(observers, observers)
    sub = Measurements(
        z.gps[observers],
        z.gps_valid[observers],
        z.robots[pairs],
        z.robots_valid[pairs],
        z.targets[np.ix_(observers, seen)],
        z.targets_valid[np.ix_(observers, seen)],
    )
    return seen, observers, sub


def update_targets(
    mean: np.ndarray,
    cov: np.ndarray,
    robot_positions: np.ndarray,
    z: Measurements,
    model: SystemModel,
    observer_cov: np.ndarray | None = None,
    readers: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Every target's update from every robot's measurement of it, batched over targets.

    mean: (M, d), cov: (M, d, d) prior; robot_positions: (N, 2), taken as known (the
    paper's filter), or with ``observer_cov`` (N, 2, 2) as uncertain, their position
    covariances added to each reading's noise; ``readers`` (M,): how many robots read
    each target this step, for ``model.observer_correlation: bounded`` (default: those
    whose readings z holds).
    """
    seen, observers, sub = measured(z)
    if seen.size < mean.shape[0] or observers.size < robot_positions.shape[0]:
        # A target nobody measured keeps its prior, exactly; a robot that measured no
        # target adds nothing (a consensus node's own update: one robot, a few targets).
        mean, cov = mean.copy(), cov.copy()
        if seen.size:
            mean[seen], cov[seen] = update_targets(
                mean[seen],
                cov[seen],
                robot_positions[observers],
                sub,
                model,
                None if observer_cov is None else observer_cov[observers],
                None if readers is None else np.asarray(readers)[seen],
            )
        return mean, cov

    def picked(rows):
        return None if readers is None else np.asarray(readers)[rows]

    def measure(x, rows):
        return target_information(x, robot_positions, z, model, rows, observer_cov, picked(rows))

    def residual(x, rows):
        return target_whitened_residuals(
            x[:, :2], robot_positions, z, model, rows, observer_cov, picked(rows)
        )

    iterations = 1 if model.target_sensor.linear else model.ekf_iterations
    return iterated_update(mean, cov, measure, residual, iterations)


def likely_readers(belief: Belief, sensing_range: float | None, sigmas: float = 3.0):
    """(M,) how many of the belief's robots may read each target this step, for a robot
    that holds its own readings only (``model.observer_correlation: bounded``): every
    robot without a sensing range; with one, those whose estimated distance to the target
    is within the range plus ``sigmas`` standard deviations of the pair's position
    estimates (a count too high is still a bound, one too low is not); at least 1."""
    n, m = belief.n_robots, belief.target_mean.shape[0]
    if sensing_range is None:
        return np.full(m, max(n, 1))
    robot_blocks = belief.robot_cov.reshape(n, 2, n, 2)[np.arange(n), :, np.arange(n)]
    spread = (
        np.linalg.eigvalsh(robot_blocks)[:, -1][None, :]
        + np.linalg.eigvalsh(belief.target_position_cov)[:, -1][:, None]
    )  # (M, N): the largest variance of robot plus target
    gap = np.linalg.norm(belief.target_positions[:, None] - belief.robot_mean[None], axis=-1)
    return np.maximum((gap <= sensing_range + sigmas * np.sqrt(spread)).sum(axis=1), 1)


def observer_covariances(robot_cov: np.ndarray, model: SystemModel) -> np.ndarray | None:
    """Each robot's position covariance P_ii (N, 2, 2) for the target update, with
    ``model.observer_uncertainty``; else None (the paper's filter)."""
    if not model.config.observer_uncertainty:
        return None
    n = robot_cov.shape[0] // 2
    blocks = robot_cov.reshape(n, 2, n, 2).transpose(0, 2, 1, 3)
    return blocks[np.arange(n), np.arange(n)]


class DecoupledEKF:
    """The paper's estimator: robots first, then targets at the robots' posterior means
    (``model.observer_uncertainty``: with the robots' posterior position covariances in
    the target readings' noise)."""

    def __init__(self, model: SystemModel):
        self.model = model

    def predict(self, belief: Belief, u: np.ndarray) -> Belief:
        return predict(belief, u, self.model)

    def update(self, belief: Belief, z: Measurements, readers=None) -> Belief:
        """``readers``: see :func:`update_targets` (a team robot's own update, whose z
        holds its own readings only, gives :func:`likely_readers`)."""
        robot_mean, robot_cov = update_robots(belief.robot_mean, belief.robot_cov, z, self.model)
        observer_cov = observer_covariances(robot_cov, self.model)
        target_mean, target_cov = update_targets(
            belief.target_mean, belief.target_cov, robot_mean, z, self.model, observer_cov, readers
        )
        return Belief(robot_mean, robot_cov, target_mean, target_cov)
