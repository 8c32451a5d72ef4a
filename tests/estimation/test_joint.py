"""The joint EKF: it reduces to the decoupled one when robots are certain, stays SPD, and
is consistent where the decoupled one is not."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from problems import random_belief

from safetrack.config import ModelConfig, load_scenario
from safetrack.estimation.belief import Belief
from safetrack.estimation.ekf import DecoupledEKF
from safetrack.estimation.joint import JointEKF, joint_covariance
from safetrack.models import SystemModel
from safetrack.models.measurements import draw_measurements
from safetrack.sim.loop import run_scenario


def test_with_certain_robots_the_joint_update_is_the_decoupled_one():
    rng = np.random.default_rng(0)
    model = SystemModel.from_config(ModelConfig(ekf_iterations=1))
    b = random_belief(rng, 3, 4)
    b = Belief(b.robot_mean, 1e-12 * np.eye(6), b.target_mean, b.target_cov)
    z = draw_measurements(model, b.robot_mean, b.target_positions + rng.normal(0, 1, (4, 2)), rng)
    joint, decoupled = JointEKF(model).update(b, z), DecoupledEKF(model).update(b, z)
    np.testing.assert_allclose(joint.target_mean, decoupled.target_mean, atol=1e-6)
    np.testing.assert_allclose(joint.target_cov, decoupled.target_cov, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(joint.robot_mean, decoupled.robot_mean, atol=1e-9)


@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 4),
    m=st.integers(1, 3),
    target_model=st.sampled_from(["random_walk", "constant_velocity"]),
)
@settings(max_examples=30, deadline=None)
def test_joint_covariance_stays_spd_and_its_blocks_are_the_marginals(seed, n, m, target_model):
    rng = np.random.default_rng(seed)
    model = SystemModel.from_config(ModelConfig(target_model=target_model, ekf_iterations=5))
    b = random_belief(rng, n, m, model.target_motion.dim)
    truth_r, truth_t = b.robot_mean.copy(), b.target_positions + rng.normal(0, 3, (m, 2))
    ekf = JointEKF(model)
    for _ in range(10):
        u = rng.uniform(-1, 1, (n, 2))
        truth_r = truth_r + u
        b = ekf.update(ekf.predict(b, u), draw_measurements(model, truth_r, truth_t, rng))
        P = b.joint_cov
        np.testing.assert_allclose(P, P.T, atol=1e-12 * np.abs(P).max())
        assert np.linalg.eigvalsh(P).min() > 0
        np.testing.assert_array_equal(b.robot_cov, P[: 2 * n, : 2 * n])
        d = model.target_motion.dim
        for j in range(m):  # each target's marginal is its block of the joint covariance
            block = slice(2 * n + d * j, 2 * n + d * (j + 1))
            np.testing.assert_array_equal(b.target_cov[j], P[block, block])
        # ... and the joint filter keeps what the decoupled one drops: robot-target
        # correlation from the range-bearing measurements.
        assert np.abs(P[: 2 * n, 2 * n :]).max() > 1e-6
        # A belief without a joint covariance is read as the block diagonal of its marginals.
        marginals = Belief(b.robot_mean, b.robot_cov, b.target_mean, b.target_cov)
        expected = np.zeros_like(P)
        expected[: 2 * n, : 2 * n] = b.robot_cov
        for j in range(m):
            block = slice(2 * n + d * j, 2 * n + d * (j + 1))
            expected[block, block] = b.target_cov[j]
        np.testing.assert_array_equal(joint_covariance(marginals), expected)


def test_joint_filter_is_consistent_where_the_decoupled_one_is_overconfident():
    scenario = load_scenario("paper-n5m5", steps=30)
    nees = {}
    for estimator in ("decoupled", "joint"):
        model = scenario.model.model_copy(update={"estimator": estimator})
        metrics = run_scenario(scenario.model_copy(update={"model": model})).metrics[1:]
        nees[estimator] = np.mean([row["nees_targets"] for row in metrics])
    assert nees["joint"] < 2.0 < nees["decoupled"]
