"""The decoupled EKF: hand-computed updates, Joseph-form invariants, the iterated update."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from problems import random_belief

from safetrack.config import ModelConfig, load_scenario
from safetrack.estimation import ekf
from safetrack.estimation.belief import Belief
from safetrack.estimation.ekf import (
    DecoupledEKF,
    compressed,
    iterated_update,
    joseph_update,
    likely_readers,
    target_information,
    target_whitened_residuals,
    update_robots,
    update_targets,
)
from safetrack.models import SystemModel
from safetrack.models.measurements import Measurements, draw_measurements
from safetrack.sim.loop import run_scenario

DATA = Path(__file__).parents[1] / "data"


def measurements(n, m, gps=None, robots=None, robots_valid=None, targets=None):
    return Measurements(
        gps=np.zeros((n, 2)) if gps is None else np.asarray(gps, float),
        gps_valid=np.ones(n, bool) if gps is not None else np.zeros(n, bool),
        robots=np.zeros((n, n, 2)) if robots is None else robots,
        robots_valid=np.zeros((n, n), bool) if robots_valid is None else robots_valid,
        targets=np.zeros((n, m, 2)) if targets is None else np.asarray(targets, float),
        targets_valid=np.ones((n, m), bool),
    )


def test_gps_update_hand_values():
    # prior N((0, 0), I), z = (1, 2), R = I: K = 1/2
    model = SystemModel.from_config(ModelConfig())
    x, P = update_robots(np.zeros((1, 2)), np.eye(2), measurements(1, 0, gps=[[1, 2]]), model)
    np.testing.assert_allclose(x, [[0.5, 1.0]], rtol=1e-12)
    np.testing.assert_allclose(P, 0.5 * np.eye(2), rtol=1e-12)


def test_gps_update_hand_values_with_a_gps_variance_of_4():
    # prior N((0, 0), I), z = (5, 0), R = 4 I: K = 1 / 5, P = 4 / 5 I
    model = SystemModel.from_config(ModelConfig(gps_std=2.0))
    x, P = update_robots(np.zeros((1, 2)), np.eye(2), measurements(1, 0, gps=[[5, 0]]), model)
    np.testing.assert_allclose(x, [[1.0, 0.0]], rtol=1e-12)
    np.testing.assert_allclose(P, 0.8 * np.eye(2), rtol=1e-12)


def test_relative_update_hand_values():
    # Robot 0 at (0, 0) sees robot 1 at (4, 0): R = (0.09 + 0.01 * 16) I = 0.25 I,
    # H = [-I, I], S = 2.25 I, K = [-I; I] / 2.25, innovation (0.5, 0.5).
    model = SystemModel.from_config(ModelConfig())
    z_rel = np.zeros((2, 2, 2))
    z_rel[0, 1] = [4.5, 0.5]
    valid = np.array([[False, True], [False, False]])
    z = measurements(2, 0, robots=z_rel, robots_valid=valid)
    x, P = update_robots(np.array([[0.0, 0.0], [4.0, 0.0]]), np.eye(4), z, model)
    g = 0.5 / 2.25
    np.testing.assert_allclose(x, [[-g, -g], [4 + g, g]], rtol=1e-12)
    expected = np.eye(4) - np.kron([[1, -1], [-1, 1]], np.eye(2)) / 2.25
    np.testing.assert_allclose(P, expected, rtol=1e-12, atol=1e-15)


def test_range_bearing_update_hand_values():
    # Robot at the origin, target prior N((3, 4), I); z = (5.5, atan2(4, 3) + 0.1).
    # The rows a = (3, 4)/d_s and b = (-4, 3)/d_s^2 of H are orthogonal: S is diagonal.
    model = SystemModel.from_config(ModelConfig(ekf_iterations=1))
    z = measurements(1, 1, targets=[[[5.5, math.atan2(4, 3) + 0.1]]])
    x, P = update_targets(np.array([[3.0, 4.0]]), np.eye(2)[None], np.zeros((1, 2)), z, model)
    ds2 = 25.25
    a = np.array([3.0, 4.0]) / math.sqrt(ds2)
    b = np.array([-4.0, 3.0]) / ds2
    s0, s1 = 25 / ds2 + 0.34, 25 / ds2**2 + 0.0025
    np.testing.assert_allclose(x[0], [3, 4] + a * 0.5 / s0 + b * 0.1 / s1, rtol=1e-12)
    expected_P = np.eye(2) - np.outer(a, a) / s0 - np.outer(b, b) / s1
    np.testing.assert_allclose(P[0], expected_P, rtol=1e-12, atol=1e-15)


def test_joseph_form_equals_short_form_for_the_optimal_gain():
    rng = np.random.default_rng(3)
    P = random_belief(rng, 3, 0).robot_cov[None]
    H = rng.standard_normal((1, 4, 6))
    var = rng.uniform(0.1, 1, (1, 4))
    _, P_joseph = joseph_update(np.zeros((1, 6)), P, np.zeros((1, 4)), H, var)
    S = H[0] @ P[0] @ H[0].T + np.diag(var[0])
    K = P[0] @ H[0].T @ np.linalg.inv(S)
    np.testing.assert_allclose(P_joseph[0], (np.eye(6) - K @ H[0]) @ P[0], atol=1e-12)


def test_compressed_robot_update_equals_one_stacked_update():
    rng = np.random.default_rng(4)
    model = SystemModel.from_config(ModelConfig())
    belief = random_belief(rng, 3, 0)
    truth = belief.robot_mean + rng.normal(0, 1, (3, 2))
    z = draw_measurements(model, truth, np.zeros((0, 2)), rng)
    x, P = update_robots(belief.robot_mean, belief.robot_cov, z, model)
    # The same measurements stacked into one H for one Joseph update.
    rows_H, rows_r, rows_var = [], [], []
    for i in range(3):
        E_i = np.zeros((2, 6))
        E_i[:, 2 * i : 2 * i + 2] = np.eye(2)
        rows_H.append(E_i)
        rows_r.append(z.gps[i] - belief.robot_mean[i])
        rows_var.append(np.full(2, model.gps_var))
        for j in range(3):
            if i != j:
                E = np.zeros((2, 6))
                E[:, 2 * j : 2 * j + 2] += np.eye(2)
                E[:, 2 * i : 2 * i + 2] -= np.eye(2)
                delta = belief.robot_mean[j] - belief.robot_mean[i]
                rows_H.append(E)
                rows_r.append(z.robots[i, j] - delta)
                rows_var.append(np.full(2, 0.09 + 0.01 * delta @ delta))
    xb, Pb = joseph_update(
        belief.robot_mean.reshape(1, -1),
        belief.robot_cov[None],
        np.concatenate(rows_r)[None],
        np.concatenate(rows_H)[None],
        np.concatenate(rows_var)[None],
    )
    np.testing.assert_allclose(x.reshape(-1), xb[0], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(P, Pb[0], rtol=1e-10, atol=1e-13)


@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 4),
    m=st.integers(1, 3),
    target_model=st.sampled_from(["random_walk", "constant_velocity"]),
    robot_sensor=st.sampled_from(["relative", "range_bearing"]),
)
@settings(max_examples=100, deadline=None)
def test_covariances_stay_symmetric_positive_definite(seed, n, m, target_model, robot_sensor):
    """20 predict/update steps per example, 100 examples: 2000 updates of each filter."""
    rng = np.random.default_rng(seed)
    model = SystemModel.from_config(
        ModelConfig(target_model=target_model, robot_sensor=robot_sensor, ekf_iterations=5)
    )
    d = model.target_motion.dim
    belief = random_belief(rng, n, m, d)
    belief = Belief(
        belief.robot_mean, 25 * belief.robot_cov, belief.target_mean, 1e3 * belief.target_cov
    )
    truth_r = belief.robot_mean + rng.normal(0, 5, (n, 2))
    truth_t = belief.target_mean[:, :2] + rng.normal(0, 30, (m, 2))
    ekf = DecoupledEKF(model)
    for _ in range(20):
        u = rng.uniform(-1, 1, (n, 2))
        truth_r = truth_r + u + rng.normal(0, 0.1, (n, 2))
        truth_t = truth_t + rng.normal(0, 0.5, (m, 2))
        belief = ekf.update(ekf.predict(belief, u), draw_measurements(model, truth_r, truth_t, rng))
        for P in [belief.robot_cov, *belief.target_cov]:
            assert np.all(np.isfinite(P))
            np.testing.assert_allclose(P, P.T, rtol=0, atol=1e-12 * np.abs(P).max())
            assert np.linalg.eigvalsh(P).min() > 0


def test_iterated_update_converges_from_a_very_poor_prior():
    """P_T0 = 1000 I: the plain EKF lands tens of metres off; the iterated update does not."""
    errors = {}
    for iterations in (1, 20):
        model = SystemModel.from_config(ModelConfig(ekf_iterations=iterations))
        err = []
        for seed in range(100):
            rng = np.random.default_rng(seed)
            robots = rng.uniform(-2, 2, (5, 2))
            truth = rng.uniform(-3, 3, (5, 2))
            prior = truth + math.sqrt(1000) * rng.standard_normal(truth.shape)
            z = draw_measurements(model, robots, truth, rng)
            x, _ = update_targets(prior, np.tile(1000 * np.eye(2), (5, 1, 1)), robots, z, model)
            err.append(np.linalg.norm(x - truth, axis=1))
        errors[iterations] = np.concatenate(err)
    assert np.median(errors[1]) > 10.0
    assert np.median(errors[20]) < 0.2
    assert np.max(errors[20]) < 1.0


def test_compressed_carries_the_information_of_a_few_rows_exactly():
    """A robot's own readings inform a few rows: the pseudo-measurement is built on those
    alone (rows outside are zero columns of H) and still has H^T H = Lambda, H^T y = eta;
    with no information at all it is one zero row."""
    rng = np.random.default_rng(5)
    a = rng.standard_normal((3, 4))
    Lambda, eta = np.zeros((1, 10, 10)), np.zeros((1, 10))
    rows = np.array([1, 2, 6, 7])
    Lambda[0][np.ix_(rows, rows)] = a.T @ a  # rank 3 on 4 rows
    eta[0, rows] = a.T @ rng.standard_normal(3)
    y, H = compressed(Lambda, eta)
    assert H.shape == (1, 4, 10) and not H[0][:, np.setdiff1d(np.arange(10), rows)].any()
    np.testing.assert_allclose(H[0].T @ H[0], Lambda[0], atol=1e-12)
    np.testing.assert_allclose(H[0].T @ y[0], eta[0], atol=1e-12)
    y, H = compressed(np.zeros((1, 10, 10)), np.zeros((1, 10)))
    assert not H.any() and not y.any()


def test_observer_uncertainty_adds_j_p_jt_to_the_reading_noise():
    """model.observer_uncertainty: the hand case above with the robot's position
    covariance c I: a and b are orthogonal, so J c I J^T = c diag(|a|^2, |b|^2) and S
    stays diagonal; with c = 0 it is the paper's update."""
    model = SystemModel.from_config(ModelConfig(ekf_iterations=1))
    z = measurements(1, 1, targets=[[[5.5, math.atan2(4, 3) + 0.1]]])
    prior = (np.array([[3.0, 4.0]]), np.eye(2)[None], np.zeros((1, 2)), z, model)
    paper = update_targets(*prior)
    for got, want in zip(update_targets(*prior, np.zeros((1, 2, 2))), paper, strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
    c, ds2 = 0.7, 25.25
    x, P = update_targets(*prior, c * np.eye(2)[None])
    a = np.array([3.0, 4.0]) / math.sqrt(ds2)
    b = np.array([-4.0, 3.0]) / ds2
    s0, s1 = 25 / ds2 + 0.34 + c * a @ a, 25 / ds2**2 + 0.0025 + c * b @ b
    np.testing.assert_allclose(x[0], [3, 4] + a * 0.5 / s0 + b * 0.1 / s1, rtol=1e-12)
    expected_P = np.eye(2) - np.outer(a, a) / s0 - np.outer(b, b) / s1
    np.testing.assert_allclose(P[0], expected_P, rtol=1e-12, atol=1e-15)


def test_observer_uncertainty_makes_the_target_filter_consistent():
    """The paper's decoupled filter treats the robots' positions as known and is
    overconfident about targets (NEES about 4 on paper-n4m5); adding each observer's
    position covariance to its readings' noise brings the mean NEES per dimension to
    about 1, without larger errors."""
    from safetrack.config import load_scenario
    from safetrack.sim.loop import run_scenario

    late = {}
    for flag in (False, True):
        scenario = load_scenario("paper-n4m5", steps=60)
        model = scenario.model.model_copy(update={"observer_uncertainty": flag})
        rows = run_scenario(scenario.model_copy(update={"model": model})).metrics[5:]
        late[flag] = {k: np.mean([r[k] for r in rows]) for k in ("nees_targets", "sq_err_targets")}
    assert late[False]["nees_targets"] > 2.5
    assert 0.5 < late[True]["nees_targets"] < 1.5
    assert late[True]["sq_err_targets"] < 1.1 * late[False]["sq_err_targets"]


def test_bounded_observer_correlation_stays_consistent_when_robot_errors_are_shared():
    """Six robots around five targets, their position estimates off by one common error
    (a team that localises itself by relative readings shares such an error): taking the
    errors as independent counts it six times over (NEES per dimension near 3); the
    bound, each reading's observer term times the number of its target's readers, keeps
    the target posterior consistent (NEES at most 1) for every correlation."""
    angles = np.linspace(0, 2 * np.pi, 6, endpoint=False)
    robots = 8.0 * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    shared, own = 0.5, 0.05  # common and per-robot position variances, m^2
    observer_cov = np.tile((shared + own) * np.eye(2), (6, 1, 1))
    nees = {}
    for correlation in ("independent", "bounded"):
        config = ModelConfig(observer_uncertainty=True, observer_correlation=correlation)
        model = SystemModel.from_config(config)
        rng = np.random.default_rng(3)
        values = []
        for _ in range(300):
            truth = rng.uniform(-2, 2, (5, 2))
            z = draw_measurements(model, robots, truth, rng)
            error = math.sqrt(shared) * rng.standard_normal(2)
            estimates = robots + error + math.sqrt(own) * rng.standard_normal((6, 2))
            prior = truth + 2.0 * rng.standard_normal(truth.shape)
            cov = np.tile(4.0 * np.eye(2), (5, 1, 1))
            x, P = update_targets(prior, cov, estimates, z, model, observer_cov)
            e = x - truth
            values.append(np.einsum("mi,mi->m", e, np.linalg.solve(P, e[..., None])[..., 0]))
        nees[correlation] = float(np.mean(values)) / 2
    assert nees["independent"] > 2.0
    assert 0.5 < nees["bounded"] <= 1.1


def test_likely_readers_count_the_robots_that_may_see_a_target():
    """Without a sensing range every robot reads every target; with one, the robots
    within it of the target's estimate, plus three standard deviations of the pair's
    estimates; never fewer than one."""
    robots = np.array([[0.0, 0.0], [10.0, 0.0], [13.0, 0.0]])
    targets = np.array([[0.0, 0.0], [0.0, 11.5], [100.0, 0.0]])
    sharp = Belief(robots, 1e-6 * np.eye(6), targets, np.tile(1e-6 * np.eye(2), (3, 1, 1)))
    np.testing.assert_array_equal(likely_readers(sharp, None), [3, 3, 3])
    np.testing.assert_array_equal(likely_readers(sharp, 12.0), [2, 1, 1])
    vague = Belief(robots, 0.25 * np.eye(6), targets, np.tile(0.25 * np.eye(2), (3, 1, 1)))
    # 12 + 3 sqrt(0.5) = 14.1 m: robot 2 (13 m) may see target 0, robot 1 (15.2 m) not 1
    np.testing.assert_array_equal(likely_readers(vague, 12.0), [3, 1, 1])


def test_each_target_updates_alone():
    """The iterated update runs the targets as a batch and drops each one once it has
    converged; every target's posterior is the one it gets updated on its own."""
    model = SystemModel.from_config(ModelConfig())
    for seed in range(5):
        rng = np.random.default_rng(seed)
        robots = rng.uniform(-2, 2, (4, 2))
        truth = rng.uniform(-4, 4, (6, 2))
        cov = np.tile(30 * np.eye(2), (6, 1, 1))
        prior = truth + math.sqrt(30) * rng.standard_normal(truth.shape)
        z = draw_measurements(model, robots, truth, rng)
        x, P = update_targets(prior, cov, robots, z, model)
        for j in range(6):
            z_j = Measurements(
                z.gps,
                z.gps_valid,
                z.robots,
                z.robots_valid,
                z.targets[:, [j]],
                z.targets_valid[:, [j]],
            )
            x_j, P_j = update_targets(prior[[j]], cov[[j]], robots, z_j, model)
            np.testing.assert_allclose(x_j[0], x[j], rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(P_j[0], P[j], rtol=1e-12, atol=1e-15)


def test_absent_measurements_change_nothing():
    model = SystemModel.from_config(ModelConfig())
    z = measurements(2, 1)
    z = Measurements(
        z.gps, z.gps_valid, z.robots, z.robots_valid, z.targets, np.zeros((2, 1), bool)
    )
    mean, cov = np.array([[1.0, 2.0]]), 7 * np.eye(2)[None]
    x, P = update_targets(mean, cov, np.zeros((2, 2)), z, model)
    np.testing.assert_array_equal(x, mean)
    np.testing.assert_allclose(P, cov)


def traced_update(prior_x, prior_P, measure, residual, iterations):
    """:func:`iterated_update` and, per batch row, the points it went through: every
    linearisation point (the prior first), then the estimate."""
    points = [[x] for x in prior_x]
    calls = []

    def measuring(x, rows):
        calls.append((np.asarray(rows), x.copy()))
        return measure(x, rows)

    x, P = iterated_update(prior_x, prior_P, measuring, residual, iterations)
    for rows, x_lin in calls[1:]:
        for b, point in zip(rows, x_lin, strict=True):
            points[b].append(point)
    for b, point in enumerate(x):
        points[b].append(point)
    return (
        x,
        P,
        [np.array(p) for p in points],
        [sum(b in r for r, _ in calls) for b in range(len(x))],
    )


def uphill_steps(costs, points):
    """How many of the steps between consecutive points do not lower the cost; a step
    that does not move (a row stopping) may keep it."""
    moved = np.any(np.diff(points, axis=0) != 0, axis=-1)
    rises = np.diff(costs)
    return int(np.sum(np.where(moved, rises >= 0, rises > 0)))


def test_iterated_update_lowers_the_cost_at_every_step_next_to_a_robot():
    """A target 0.12 m from a robot (a paper-n4m5 update): the softened Jacobian's
    Gauss-Newton steps there go uphill on the exact MAP cost even when short; every step
    taken lowers that cost (computed here from the sensor model), and the update stops
    in fewer than 10 iterations."""
    data = json.loads((DATA / "ekf_cycle.json").read_text())
    model = SystemModel.from_config(ModelConfig(**data["model"]))
    robots, readings = np.array(data["robots"]), np.array(data["readings"])
    n = robots.shape[0]
    z = measurements(n, 1, targets=readings[:, None, :])
    prior_x, prior_P = np.array([data["prior_mean"]]), np.array([data["prior_cov"]])

    def measure(x, rows):
        return target_information(x, robots, z, model, rows)

    def residual(x, rows):
        return target_whitened_residuals(x, robots, z, model, rows)

    iterations = model.ekf_iterations
    x, P, (points,), (linearisations,) = traced_update(
        prior_x, prior_P, measure, residual, iterations
    )
    sensor, information = model.target_sensor, np.linalg.inv(prior_P[0])

    def cost(point):
        e, delta = point - prior_x[0], point - robots
        r = sensor.residual(readings, sensor.h(delta))
        return e @ information @ e + np.sum(r**2 / sensor.noise_variances(delta))

    costs = np.array([cost(p) for p in points])
    assert uphill_steps(costs, points) == 0, costs
    assert linearisations < 10
    for got, want in zip((x, P), update_targets(prior_x, prior_P, robots, z, model), strict=True):
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize(
    "name", ["paper-n4m5", "paper-n5m5", "paper-n6m5", "team-n20m20-range", "gps-denied-n5m5"]
)
def test_no_update_of_a_full_run_reaches_the_iteration_cap_or_goes_uphill(name, monkeypatch):
    """Every iterated update of a full (centralized) run: no row needs all of
    ``model.ekf_iterations`` linearisations, and every step lowers the MAP cost."""
    seen = {"rows": 0, "capped": 0, "uphill": 0}

    def counting(prior_x, prior_P, measure, residual, iterations):
        if iterations == 1:
            return iterated_update(prior_x, prior_P, measure, residual, iterations)
        x, P, points, linearisations = traced_update(
            prior_x, prior_P, measure, residual, iterations
        )
        information = np.linalg.inv(prior_P)
        for b, p in enumerate(points):
            e = p - prior_x[b]
            w = residual(p, np.full(len(p), b))
            costs = np.einsum("ki,ij,kj->k", e, information[b], e) + np.sum(w * w, axis=-1)
            seen["uphill"] += uphill_steps(costs, p)
        seen["rows"] += len(points)
        seen["capped"] += sum(k == iterations for k in linearisations)
        return x, P

    monkeypatch.setattr(ekf, "iterated_update", counting)
    run_scenario(load_scenario(name))
    assert seen["rows"] > 200
    assert seen["capped"] == 0 and seen["uphill"] == 0, seen
