"""The GPS gate (reference 8): chi-square test of each fix, rejection counts, the reset."""

import numpy as np
import pytest
from scipy.stats import chi2

from safetrack.config import GpsConfig, ModelConfig
from safetrack.estimation import filter_step, planning_model
from safetrack.estimation.belief import Belief
from safetrack.estimation.ekf import DecoupledEKF
from safetrack.estimation.gps import GpsGate, chi2_quantile_2dof
from safetrack.models import SystemModel
from safetrack.models.measurements import Measurements


def fixes_only(gps: np.ndarray, valid=None) -> Measurements:
    """Measurements holding GPS fixes (N, 2) and nothing else."""
    n = gps.shape[0]
    return Measurements(
        gps=gps,
        gps_valid=np.ones(n, dtype=bool) if valid is None else np.asarray(valid),
        robots=np.zeros((n, n, 2)),
        robots_valid=np.zeros((n, n), dtype=bool),
        targets=np.zeros((n, 1, 2)),
        targets_valid=np.zeros((n, 1), dtype=bool),
    )


def belief_at(mean: np.ndarray, var: float) -> Belief:
    n = mean.shape[0]
    return Belief(mean, var * np.eye(2 * n), np.zeros((1, 2)), np.eye(2)[None])


@pytest.mark.parametrize("p", [0.5, 0.9, 0.99, 0.999, 0.99999])
def test_closed_form_quantile_is_the_chi_square_quantile(p):
    assert chi2_quantile_2dof(p) == pytest.approx(chi2.ppf(p, 2), rel=1e-12)


def test_a_bias_of_8_m_is_rejected_and_counted():
    mean = np.array([[0.0, 0.0], [5.0, 0.0]])
    gate = GpsGate(GpsConfig(gate=0.999), gps_var=1.0, n_robots=2)
    fixes = mean + np.array([[8.0, 0.0], [0.3, -0.2]])  # robot 0 spoofed, robot 1 honest
    belief, z, screened = gate.screen(belief_at(mean, 0.2), fixes_only(fixes))
    assert screened.rejected.tolist() == [True, False]
    assert z.gps_valid.tolist() == [False, True] and screened.used.tolist() == [False, True]
    assert screened.counts == {"gps_fixes": 1, "gps_rejected": 1}
    assert gate.rejected_in_row.tolist() == [1, 0]
    np.testing.assert_array_equal(belief.robot_cov, 0.2 * np.eye(4))  # not touched


def test_ordinary_noise_is_rejected_at_the_gates_rate():
    """Fixes drawn from the filter's own innovation covariance S = P_ii + R: the share
    rejected is 1 - gate (0.1 % at 0.999) within four binomial standard deviations."""
    rng = np.random.default_rng(0)
    n, steps, gate_p = 1000, 300, 0.999
    P = np.kron(np.eye(n), np.array([[0.5, 0.2], [0.2, 0.3]]))  # correlated x, y
    S = P[:2, :2] + np.eye(2)
    root = np.linalg.cholesky(S)
    gate = GpsGate(GpsConfig(gate=gate_p, reset_after=10**6), gps_var=1.0, n_robots=n)
    mean = np.zeros((n, 2))
    belief = Belief(mean, P, np.zeros((1, 2)), np.eye(2)[None])
    rejected = 0
    for _ in range(steps):
        fixes = rng.standard_normal((n, 2)) @ root.T
        rejected += int(gate.screen(belief, fixes_only(fixes))[2].rejected.sum())
    draws = n * steps
    expected = (1 - gate_p) * draws
    assert abs(rejected - expected) < 4 * np.sqrt(expected * gate_p)


def test_reset_after_re_admits_a_robot_whose_truth_moved():
    """Robot 0 was carried 10 m away while its filter believes it is home: the gate
    rejects the true fixes reset_after times in a row, then accepts the next with the
    covariance inflated, and the update brings the estimate to the truth."""
    model = SystemModel.from_config(ModelConfig())
    ekf = DecoupledEKF(model)
    truth = np.array([[10.0, 0.0], [4.0, 0.0]])
    belief = belief_at(np.array([[0.0, 0.0], [4.0, 0.0]]), 0.3)
    gate = GpsGate(GpsConfig(gate=0.999, reset_after=3), model.gps_var, n_robots=2)
    rng = np.random.default_rng(1)
    history = []
    for _ in range(5):
        z = fixes_only(truth + 0.3 * rng.standard_normal((2, 2)))
        belief, screened = filter_step(ekf, gate, belief, z, np.zeros((2, 2)))
        history.append((bool(screened.rejected[0]), bool(screened.reset[0])))
        np.linalg.cholesky(belief.robot_cov)  # stays positive definite
    assert history[:3] == [(True, False)] * 3
    assert history[3] == (False, True)  # re-admitted, covariance inflated
    assert history[4] == (False, False)  # and consistent from then on
    assert np.linalg.norm(belief.robot_mean[0] - truth[0]) < 1.0
    assert gate.rejected_in_row.tolist() == [0, 0]


def test_no_gate_accepts_everything_and_an_outage_keeps_the_run_of_rejections():
    mean = np.zeros((1, 2))
    belief = belief_at(mean, 0.1)
    open_gate = GpsGate(GpsConfig(gate=None), 1.0, 1)
    assert open_gate.screen(belief, fixes_only(np.array([[50.0, 0.0]])))[2].used.tolist() == [True]
    gate = GpsGate(GpsConfig(gate=0.99), 1.0, 1)
    gate.screen(belief, fixes_only(np.array([[50.0, 0.0]])))
    gate.screen(belief, fixes_only(np.array([[50.0, 0.0]]), valid=[False]))  # no fix
    assert gate.rejected_in_row.tolist() == [1]


def test_reset_inflates_a_joint_covariance_too():
    mean = np.zeros((1, 2))
    joint = np.eye(4)
    belief = Belief(mean, np.eye(2), np.zeros((1, 2)), np.eye(2)[None], joint)
    gate = GpsGate(GpsConfig(gate=0.99, reset_after=1), 1.0, 1)
    gate.screen(belief, fixes_only(np.array([[20.0, 0.0]])))
    out, _, screened = gate.screen(belief, fixes_only(np.array([[20.0, 0.0]])))
    assert screened.reset.tolist() == [True]
    expected = np.eye(2) + np.diag([400.0, 0.0])
    np.testing.assert_allclose(out.robot_cov, expected)
    np.testing.assert_allclose(out.joint_cov[:2, :2], expected)
    np.testing.assert_allclose(out.joint_cov[2:, 2:], np.eye(2))


def test_the_next_plan_counts_robots_without_a_fix_as_gps_denied():
    model = SystemModel.from_config(ModelConfig(gps_denied=[2]))
    assert planning_model(model, np.array([True, True, False])) is model
    planned = planning_model(model, np.array([False, True, False]))
    assert planned.gps_denied == frozenset({0, 2})
    assert planned.gps_mask(3).tolist() == [False, True, False]
