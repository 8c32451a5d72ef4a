"""The CBF-QP safety filter: the exact discrete-time guarantee, recovery, fallbacks."""

import time

import numpy as np
import pytest
from problems import random_spd

from safetrack.config import SafetyConfig
from safetrack.safety.cbf import ConnectivityMode, QPStatus, SafetyFilter, margins
from safetrack.safety.connectivity import algebraic_connectivity, pairwise_distances

U_MAX = 1.0


def random_safe_configuration(rng, config: SafetyConfig):
    """Positions (N, 2) and a covariance whose margin-inflated constraints all hold."""
    while True:
        n = int(rng.integers(2, 8))
        cov = random_spd(rng, 2 * n, float(rng.choice([0.01, 0.1, 0.5])))
        m = margins(cov, config.margin_sigmas, config.margin_cap)
        positions = [np.zeros(2)]
        while len(positions) < n:
            anchor = positions[int(rng.integers(len(positions)))]
            angle = rng.uniform(0, 2 * np.pi)
            radius = rng.uniform(config.d_min, config.comm_range - 1.0)
            positions.append(anchor + radius * np.array([np.cos(angle), np.sin(angle)]))
        positions = np.array(positions)
        d = pairwise_distances(positions)
        iu = np.triu_indices(n, 1)
        if np.all(d[iu] >= config.d_min + m[iu]) and (
            algebraic_connectivity(positions, config.comm_range, m) >= config.eps
        ):
            return positions, cov, m


@pytest.mark.parametrize("kappa", [0.0, 2.0])
@pytest.mark.parametrize("gamma", [1.0, 0.3])
def test_safe_now_means_planned_safe(kappa, gamma):
    """reference 2.7: if xhat(t-1) satisfies the constraints, xhat(t-1) + u does too."""
    config = SafetyConfig(margin_sigmas=kappa, gamma_collision=gamma)
    safety = SafetyFilter(config, U_MAX)
    rng = np.random.default_rng(int(10 * kappa + 100 * gamma))
    for _ in range(150):
        positions, cov, m = random_safe_configuration(rng, config)
        n = positions.shape[0]
        u_des = rng.uniform(-2.0, 2.0, (n, 2))
        result = safety.filter(positions, cov, u_des)
        assert result.status is QPStatus.SOLVED
        assert result.mode is ConnectivityMode.PESSIMISTIC
        assert np.all(np.linalg.norm(result.u, axis=1) <= U_MAX * (1 + 1e-7))
        planned = positions + result.u
        d_planned, d_now = pairwise_distances(planned), pairwise_distances(positions)
        iu = np.triu_indices(n, 1)
        h_now = d_now[iu] ** 2 - (config.d_min + m[iu]) ** 2
        h_planned = d_planned[iu] ** 2 - (config.d_min + m[iu]) ** 2
        assert np.all(h_planned >= (1 - gamma) * h_now - 1e-6)
        assert np.all(d_planned[iu] >= config.d_min + m[iu] - 1e-6)
        lambda2 = algebraic_connectivity(planned, config.comm_range, m)
        assert lambda2 >= config.eps - 1e-12
        assert result.lambda2 == pytest.approx(lambda2)


@pytest.mark.parametrize("gamma", [1.0, 0.3])
def test_shared_rows_keep_pairs_apart_whatever_the_others_plan(gamma):
    """shared (team mode under consensus): every robot filters its own guess of the
    team's inputs and applies its own row; the rows together keep every pair's
    discrete-time guarantee, where the joint rows let each count on the other."""
    config = SafetyConfig(margin_sigmas=2.0, gamma_collision=gamma)
    shared = SafetyFilter(config, U_MAX, shared=True)
    rng = np.random.default_rng(int(10 * gamma))
    for _ in range(60):
        positions, cov, m = random_safe_configuration(rng, config)
        n = positions.shape[0]
        u = np.array(
            [shared.filter(positions, cov, rng.uniform(-2, 2, (n, 2))).u[k] for k in range(n)]
        )
        assert np.all(np.linalg.norm(u, axis=1) <= U_MAX * (1 + 1e-7))
        iu = np.triu_indices(n, 1)
        h_now = pairwise_distances(positions)[iu] ** 2 - (config.d_min + m[iu]) ** 2
        h_planned = pairwise_distances(positions + u)[iu] ** 2 - (config.d_min + m[iu]) ** 2
        assert np.all(h_planned >= (1 - gamma) * h_now - 1e-6)
    # Two robots 4 m apart, each sure the other moves away: joint rows let both close in.
    positions, cov = np.array([[0.0, 0.0], [4.0, 0.0]]), 1e-6 * np.eye(4)
    guesses = [np.array([[1.0, 0.0], [1.0, 0.0]]), np.array([[-1.0, 0.0], [-1.0, 0.0]])]
    for safety, apart in ((SafetyFilter(config, U_MAX), False), (shared, True)):
        u = np.array([safety.filter(positions, cov, g).u[k] for k, g in enumerate(guesses)])
        assert (np.linalg.norm(np.diff(positions + u, axis=0)) >= config.d_min) == apart


def test_shared_links_keep_the_team_connected_where_the_plans_agree():
    """shared with own=k: robot k keeps its share of every planned link. When every
    robot filters the same estimate and plan, the inputs they apply together keep
    lambda_2 of the margin-inflated graph at eps (the plan's own guarantee), although
    each robot moved only its own input."""
    config = SafetyConfig(margin_sigmas=2.0)
    shared = SafetyFilter(config, U_MAX, shared=True)
    joint = SafetyFilter(config, U_MAX)
    rng = np.random.default_rng(7)
    moved = 0
    for _ in range(60):
        positions, cov, m = random_safe_configuration(rng, config)
        n = positions.shape[0]
        u_des = rng.uniform(-2, 2, (n, 2))
        plan = joint.filter(positions, cov, u_des).u
        u = np.array([shared.filter(positions, cov, u_des, own=k).u[k] for k in range(n)])
        assert np.all(np.linalg.norm(u, axis=1) <= U_MAX * (1 + 1e-7))
        assert algebraic_connectivity(positions + u, config.comm_range, m) >= config.eps - 1e-9
        moved += not np.allclose(u, plan, atol=1e-6)
    assert moved > 0  # some plans needed every robot's share, not only the joint row


def test_shared_links_hold_where_each_robot_counts_on_the_other_following():
    """Two robots near the end of their radio range, each sure the other follows it
    away (its guess translates the pair): joint rows let both leave, and the link breaks;
    with each robot keeping its share of the link it holds."""
    config = SafetyConfig(margin_sigmas=2.0)
    positions, cov = np.array([[0.0, 0.0], [9.0, 0.0]]), 1e-4 * np.eye(4)
    guesses = [np.array([[-1.0, 0.0], [-1.0, 0.0]]), np.array([[1.0, 0.0], [1.0, 0.0]])]
    m = margins(cov, config.margin_sigmas, config.margin_cap)
    for safety, connected in (
        (SafetyFilter(config, U_MAX), False),
        (SafetyFilter(config, U_MAX, shared=True), True),
    ):
        u = np.array([safety.filter(positions, cov, g, own=k).u[k] for k, g in enumerate(guesses)])
        lambda2 = algebraic_connectivity(positions + u, config.comm_range, m)
        assert (lambda2 >= config.eps) == connected
        if connected:  # each still moves its own way, as far as the link allows
            assert u[0, 0] < -0.1 and u[1, 0] > 0.1


@pytest.mark.parametrize("first, second", [(9.6, 9.0), (9.6, 8.8), (9.8, 9.0), (9.5, 8.6)])
def test_a_recovering_robot_keeps_its_links_within_range_minus_margin(first, second):
    """Recovering on the nominal graph (the pessimistic one lost link 0-1), the plan may
    stretch link 1-2 while it draws 0 and 1 together; robot 2's share of that link stays
    within r_c - m_12, where the budget alone (margins 0) lets it reach past 9.4 m."""
    config = SafetyConfig(margin_sigmas=2.0)
    positions = np.array([[0.0, 0.0], [first, 0.0], [first + second, 0.0]])
    cov = 0.1 * np.eye(6)
    m = margins(cov, config.margin_sigmas, config.margin_cap)
    result = SafetyFilter(config, U_MAX, shared=True).filter(
        positions, cov, np.array([[1.0, 0.0], [0.0, 0.0], [1.0, 0.0]]), own=2
    )
    assert result.mode is ConnectivityMode.NOMINAL and result.status is QPStatus.SOLVED
    assert result.u[2, 0] > 0.0  # it still follows its plan, as far as the cap allows
    share = np.linalg.norm(positions[2] - positions[1] + 2 * result.u[2])
    assert share <= config.comm_range - m[1, 2] + 1e-6


def test_a_safe_desired_input_passes_unchanged():
    safety = SafetyFilter(SafetyConfig(margin_sigmas=0.0), U_MAX)
    positions = np.array([[0.0, 0.0], [5.0, 0.0], [2.5, 4.0]])
    u_des = np.array([[0.1, 0.0], [0.0, 0.1], [-0.1, 0.0]])
    result = safety.filter(positions, 0.01 * np.eye(6), u_des)
    np.testing.assert_allclose(result.u, u_des, atol=1e-6)
    assert result.status is QPStatus.SOLVED and result.scale == 1.0


def test_speed_limit_projects_onto_the_disc():
    safety = SafetyFilter(SafetyConfig(margin_sigmas=0.0), U_MAX)
    positions = np.array([[0.0, 0.0], [5.0, 0.0]])
    result = safety.filter(positions, 0.01 * np.eye(4), np.array([[0.0, 3.0], [0.0, -3.0]]))
    # On the cone's boundary a solver tolerance e in |u| allows sqrt(e) across it.
    np.testing.assert_allclose(result.u, [[0.0, 1.0], [0.0, -1.0]], atol=1e-5)
    assert "speed(0)" in result.active and "speed(1)" in result.active


def test_recovery_from_a_collision_pushes_apart():
    safety = SafetyFilter(SafetyConfig(margin_sigmas=0.0), U_MAX)
    positions = np.array([[0.0, 0.0], [2.0, 0.0]])  # closer than d_min = 3
    result = safety.filter(positions, 0.01 * np.eye(4), np.zeros((2, 2)))
    assert np.linalg.norm(np.diff(positions + result.u, axis=0)) > 2.0 + 1.0


def finite_difference_gradient(f, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    gradient = np.zeros_like(x)
    for k in range(x.size):
        e = np.zeros_like(x)
        e.flat[k] = h
        gradient.flat[k] = (f(x + e) - f(x - e)) / (2 * h)
    return gradient


def slsqp(objective, x0, rows, speeds, n_robots, u_max):
    """An independent solve of a filter QP with scipy's SLSQP: ``rows`` (x -> values >= 0),
    the speed limits as |u_i|^2 <= u_max^2 on the first 2 n_robots variables."""
    from scipy.optimize import minimize

    constraints = [{"type": "ineq", "fun": row} for row in rows]
    if speeds:
        constraints += [
            {"type": "ineq", "fun": lambda x, i=i: u_max**2 - x[2 * i] ** 2 - x[2 * i + 1] ** 2}
            for i in range(n_robots)
        ]
    return minimize(
        objective,
        x0,
        constraints=constraints,
        method="SLSQP",
        options={"ftol": 1e-16, "maxiter": 1000},
    ).x


def test_disconnected_pessimistic_graph_recovers_on_the_nominal_one():
    """The answer is the QP of the module docstring on the nominal graph, solved here
    with SLSQP and lambda_2's gradient by finite differences."""
    config = SafetyConfig(margin_sigmas=2.0, margin_cap=1.0)
    safety = SafetyFilter(config, U_MAX)
    positions = np.array([[0.0, 0.0], [9.5, 0.0]])  # inside r_c = 10, but not with margins
    u_des = np.array([[-1.0, 0.0], [1.0, 0.0]])
    result = safety.filter(positions, np.eye(4), u_des)
    assert result.mode is ConnectivityMode.NOMINAL and result.status is QPStatus.SOLVED

    def lambda2(x):
        return algebraic_connectivity(x.reshape(2, 2), config.comm_range)

    beta = finite_difference_gradient(lambda2, positions.ravel())
    bound = -config.gamma_connectivity * (lambda2(positions.ravel()) - config.eps)
    expected = slsqp(
        lambda u: 0.5 * np.sum((u - u_des.ravel()) ** 2),
        np.zeros(4),
        [lambda u: beta @ u - bound],
        True,
        2,
        U_MAX,
    )
    np.testing.assert_allclose(result.u.ravel() / result.scale, expected, atol=1e-6)
    assert result.active == ("connectivity",)
    # lambda_2 is below eps here: the row pulls the pair together against u_des.
    assert result.u[0, 0] > 0.1 and result.u[1, 0] < -0.1
    before = algebraic_connectivity(positions, config.comm_range)
    assert algebraic_connectivity(positions + result.u, config.comm_range) > before


def test_disconnected_team_draws_the_closest_pair_together():
    """The reconnect row of the module docstring, -d/dt |p_i - p_j|^2 >= -gamma ((0.8 r_c)^2
    - |p_i - p_j|^2) on the closest pair of different components, solved independently."""
    from safetrack.safety.cbf import RECONNECT_FRACTION

    config = SafetyConfig(margin_sigmas=0.0)
    safety = SafetyFilter(config, U_MAX)
    positions = np.array([[0.0, 0.0], [4.0, 0.0], [20.0, 0.0], [24.0, 0.0]])
    u_des = np.array([[0.0, 0.5], [0.0, 0.5], [0.0, 0.5], [0.0, 0.5]])
    result = safety.filter(positions, 0.01 * np.eye(8), u_des)
    assert result.mode is ConnectivityMode.RECONNECT
    assert result.active[0] == "reconnect(1,2)" and result.scale == 1.0
    gap = lambda p: p[2, 0] - p[1, 0]  # noqa: E731
    assert gap(positions + result.u) < gap(positions) - 1.0
    # Infeasible within u_max (the pair is 16 m apart): the exact-penalty QP with the
    # row's slack, solved independently.
    from safetrack.safety.cbf import SLACK_PENALTY

    d = positions[1] - positions[2]
    a = np.zeros((4, 2))
    a[1], a[2] = -2 * d, 2 * d
    norm = np.linalg.norm(a)
    bound = -config.gamma_connectivity * ((RECONNECT_FRACTION * config.comm_range) ** 2 - d @ d)
    a, bound = a.ravel() / norm, bound / norm
    expected = slsqp(
        lambda x: 0.5 * np.sum((x[:8] - u_des.ravel()) ** 2) / SLACK_PENALTY + x[8],
        np.r_[np.zeros(8), 10.0],
        [lambda x: a @ x[:8] + x[8] - bound, lambda x: x[8:]],
        True,
        4,
        U_MAX,
    )
    assert result.status is QPStatus.RELAXED
    np.testing.assert_allclose(result.u[1:3].ravel(), expected[2:6], atol=1e-6)
    # Robots outside the row keep their desired inputs (SLSQP's scaled objective is too
    # flat to pin them tighter than 1e-4, so they are checked against u_des).
    np.testing.assert_allclose(result.u[[0, 3]], u_des[[0, 3]], atol=1e-6)
    assert result.lambda2 == pytest.approx(
        algebraic_connectivity(positions + result.u, config.comm_range), abs=1e-15
    )


def test_the_papers_cubic_collision_row():
    """collision_form: paper: (p_i - p_j)^T (u_i - u_j) + h^3 / 2 >= 0 (the paper's
    eq:qp_collision_avoid with the margin), solved independently on a pair that binds."""
    config = SafetyConfig(margin_sigmas=0.0, collision_form="paper")
    safety = SafetyFilter(config, U_MAX)
    positions = np.array([[0.0, 0.0], [3.05, 0.0]])  # h = 3.05^2 - 9 = 0.3025
    u_des = np.array([[0.8, 0.0], [-0.8, 0.0]])  # straight at each other
    result = safety.filter(positions, 0.01 * np.eye(4), u_des)
    d = positions[0] - positions[1]
    h = d @ d - config.d_min**2
    a = np.r_[d, -d]
    expected = slsqp(
        lambda u: 0.5 * np.sum((u - u_des.ravel()) ** 2),
        np.zeros(4),
        [lambda u: a @ u + 0.5 * h**3],
        True,
        2,
        U_MAX,
    )
    np.testing.assert_allclose(result.u.ravel(), expected, atol=1e-6)
    assert result.active == ("collision(0,1)",)


def test_the_cubic_row_lets_a_far_pair_overshoot_where_the_discrete_one_cannot():
    """4.5 m apart, both heading in at 0.8 m: h^3 / 2 = 712 lets the paper's row pass
    them to 2.9 m in one step; the discrete row keeps the planned pair at d_min or more."""
    positions = np.array([[0.0, 0.0], [4.5, 0.0]])
    u_des = np.array([[0.8, 0.0], [-0.8, 0.0]])
    gap = lambda u: np.linalg.norm((positions + u)[0] - (positions + u)[1])  # noqa: E731
    for form, check in (
        ("paper", lambda g: g < 3.0 - 0.05),
        ("discrete", lambda g: g >= 3.0 - 1e-7),
    ):
        config = SafetyConfig(margin_sigmas=0.0, collision_form=form)
        u = SafetyFilter(config, U_MAX).filter(positions, 0.01 * np.eye(4), u_des).u
        assert check(gap(u)), (form, gap(u))


def test_backtracking_takes_the_largest_halving_that_keeps_lambda2():
    """alpha in 1, 1/2, ..., 2^-10, then 0: the first at which lambda_2(p + alpha u) >=
    the requirement, found here by brute force for requirements just either side of
    2^-10 (two robots pulled apart near the edge of r_c)."""
    from scipy.optimize import brentq

    from safetrack.safety.cbf import BACKTRACKS

    config = SafetyConfig(margin_sigmas=0.0)
    safety = SafetyFilter(config, U_MAX)
    required = config.eps
    edge = brentq(  # the separation at which lambda_2 = eps
        lambda d: algebraic_connectivity(np.array([[0, 0], [d, 0]]), config.comm_range) - required,
        5.0,
        config.comm_range,
        xtol=1e-14,
    )
    u = np.array([[-1.0, 0.0], [1.0, 0.0]])  # apart by 2 m per unit of alpha
    for fraction, expected in ((1.5, 2.0**-BACKTRACKS), (0.7, 0.0), (40.0, 2.0**-5)):
        alpha_max = fraction * 2.0**-BACKTRACKS
        positions = np.array([[0.0, 0.0], [edge - 2 * alpha_max, 0.0]])
        scale, lambda2 = safety._backtrack(positions, u, 0.0, required)
        assert scale == expected, fraction
        planned = positions + scale * u
        assert lambda2 == pytest.approx(algebraic_connectivity(planned, config.comm_range))


def test_coincident_robots_cannot_be_helped_and_are_reported_relaxed():
    safety = SafetyFilter(SafetyConfig(margin_sigmas=0.0), U_MAX)
    positions = np.array([[0.0, 0.0], [0.0, 0.0], [3.5, 0.0]])  # robots 0, 1 on one spot
    result = safety.filter(positions, 0.01 * np.eye(6), np.zeros((3, 2)))
    assert result.status is QPStatus.RELAXED  # the pair's row has no gradient: not posed
    assert np.all(np.isfinite(result.u))


def test_a_single_robot_has_only_its_speed_limit():
    safety = SafetyFilter(SafetyConfig(), U_MAX)
    result = safety.filter(np.zeros((1, 2)), np.eye(2), np.array([[3.0, 4.0]]))
    assert result.mode is ConnectivityMode.NONE and result.status is QPStatus.SOLVED
    np.testing.assert_allclose(result.u, [[0.6, 0.8]], atol=1e-6)
    assert result.slack_max == 0.0 and result.scale == 1.0 and result.active == ("speed(0)",)


def test_infeasible_rows_are_relaxed_not_fatal():
    """Three robots piled together: the collision rows cannot all hold within u_max. The
    answer is the exact-penalty QP of the module docstring (unit-gradient rows, slack
    penalty SLACK_PENALTY), solved here with SLSQP."""
    from safetrack.safety.cbf import SLACK_PENALTY

    u_max = 0.1
    safety = SafetyFilter(SafetyConfig(margin_sigmas=0.0), u_max)
    positions = np.array([[0.0, 0.0], [0.5, 0.0], [0.25, 0.4]])
    result = safety.filter(positions, 0.01 * np.eye(6), np.zeros((3, 2)))
    assert result.status is QPStatus.RELAXED and result.slack_max > 0
    gradients, bounds = [], []
    for i, j in zip(*np.triu_indices(3, 1), strict=True):
        d = positions[i] - positions[j]
        a = np.zeros((3, 2))
        a[i], a[j] = 2 * d, -2 * d
        norm = np.linalg.norm(a)
        gradients.append(a.ravel() / norm)
        bounds.append(-(d @ d - 3.0**2) / norm)  # gamma_collision = 1, d_min = 3
    G, c = np.array(gradients), np.array(bounds)
    expected = slsqp(  # variables (u, s); objective scaled by 1 / SLACK_PENALTY
        lambda x: 0.5 * x[:6] @ x[:6] / SLACK_PENALTY + x[6:].sum(),
        np.r_[np.zeros(6), np.full(3, 10.0)],
        [lambda x: G @ x[:6] + x[6:] - c, lambda x: x[6:]],
        True,
        3,
        u_max,
    )
    np.testing.assert_allclose(result.u.ravel(), expected[:6], atol=1e-5)
    assert result.slack_max == pytest.approx(expected[6:].max(), rel=1e-5)
    np.testing.assert_allclose(np.linalg.norm(result.u, axis=1), u_max, rtol=1e-6)


def test_a_failed_solve_falls_back_to_zero_input():
    safety = SafetyFilter(SafetyConfig(margin_sigmas=0.0), U_MAX)
    positions = np.array([[0.0, 0.0], [5.0, 0.0]])
    result = safety.filter(positions, 0.01 * np.eye(4), np.full((2, 2), np.nan))
    assert result.status is QPStatus.FALLBACK
    np.testing.assert_array_equal(result.u, np.zeros((2, 2)))


def test_disabled_filter_passes_u_des():
    safety = SafetyFilter(SafetyConfig(enabled=False), U_MAX)
    u_des = np.array([[3.0, 0.0]])
    start = time.perf_counter()
    result = safety.filter(np.zeros((1, 2)), np.eye(2), u_des)
    wall_ms = 1e3 * (time.perf_counter() - start)
    assert result.status is QPStatus.DISABLED and result.mode is ConnectivityMode.NONE
    np.testing.assert_array_equal(result.u, u_des)
    assert result.active == () and np.isnan(result.lambda2)
    assert result.scale == 1.0 and result.slack_max == 0.0
    assert 0.0 <= result.time_ms <= wall_ms


def test_the_reported_time_is_the_filters_own():
    safety = SafetyFilter(SafetyConfig(), U_MAX)
    positions = np.array([[0.0, 0.0], [5.0, 0.0]])
    start = time.perf_counter()
    result = safety.filter(positions, 0.01 * np.eye(4), np.zeros((2, 2)))
    wall_ms = 1e3 * (time.perf_counter() - start)
    assert 0.0 < result.time_ms <= wall_ms


def test_margins_from_the_covariance():
    # Independent robots, isotropic 0.25 each: Cov(p_i - p_j) = 0.5 I, s = sqrt(0.5).
    m = margins(0.25 * np.eye(4), kappa=2.0, cap=10.0)
    assert m[0, 1] == pytest.approx(2 * np.sqrt(0.5)) and m[0, 0] == 0.0
    # Perfectly correlated robots: the difference is certain.
    cov = np.kron(np.ones((2, 2)), 0.25 * np.eye(2))
    assert margins(cov + 1e-12 * np.eye(4), 2.0, 10.0)[0, 1] == pytest.approx(0.0, abs=1e-5)
    assert margins(100 * np.eye(4), 2.0, 1.0)[0, 1] == 1.0  # capped
    # A general covariance: kappa sqrt(largest eigenvalue of Cov(p_i - p_j)), every pair.
    rng = np.random.default_rng(0)
    A = rng.standard_normal((10, 10))
    cov = A @ A.T / 10
    m = margins(cov, 2.0, 10.0)
    for i in range(5):
        for j in range(5):
            E = np.zeros((2, 10))
            E[:, 2 * i : 2 * i + 2] += np.eye(2)
            E[:, 2 * j : 2 * j + 2] -= np.eye(2)
            largest = np.linalg.eigvalsh(E @ cov @ E.T)[-1]
            assert m[i, j] == pytest.approx(2 * np.sqrt(max(largest, 0.0)), rel=1e-12, abs=1e-7)


def test_a_reconnect_within_reach_reconnects_the_planned_team():
    """Two robots 10.2 m apart with r_c = 10: the reconnect row (aiming at 0.8 r_c) is
    feasible within u_max, so its exact bound decides the answer (solved independently),
    and the planned pair is connected again."""
    from safetrack.safety.cbf import RECONNECT_FRACTION

    config = SafetyConfig(margin_sigmas=0.0)
    safety = SafetyFilter(config, U_MAX)
    positions = np.array([[0.0, 0.0], [10.2, 0.0]])
    result = safety.filter(positions, 0.01 * np.eye(4), np.zeros((2, 2)))
    assert result.mode is ConnectivityMode.RECONNECT and result.status is QPStatus.SOLVED
    d = positions[0] - positions[1]
    bound = -config.gamma_connectivity * ((RECONNECT_FRACTION * config.comm_range) ** 2 - d @ d)
    a = np.r_[-2 * d, 2 * d]
    expected = slsqp(
        lambda u: 0.5 * np.sum(u**2), np.zeros(4), [lambda u: a @ u - bound], True, 2, U_MAX
    )
    np.testing.assert_allclose(result.u.ravel(), expected, atol=1e-6)
    planned = positions + result.u
    assert result.lambda2 == pytest.approx(
        algebraic_connectivity(planned, config.comm_range), rel=1e-12
    )
    assert result.lambda2 > 0 and result.scale == 1.0
