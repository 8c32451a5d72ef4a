"""Sensor models: hand-computed values, Jacobians against finite differences, information."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safetrack.config import ModelConfig
from safetrack.models.motion import constant_velocity, random_walk
from safetrack.models.sensors import RangeBearing, Relative, make_pair_sensor, wrap_angle

SENSORS = ["relative", "range_bearing", "range_only", "bearing_only"]
DELTA = np.array([3.0, 4.0])  # d = 5, d_s^2 = 25.25 with s = 0.5


def test_relative_hand_values():
    sensor = Relative(std0=0.3, alpha=0.01)
    np.testing.assert_array_equal(sensor.h(DELTA), DELTA)
    np.testing.assert_array_equal(sensor.jacobian(DELTA), np.eye(2))
    # 0.3^2 + 0.01 * 25 = 0.34
    np.testing.assert_allclose(sensor.noise_variances(DELTA), [0.34, 0.34], rtol=1e-12)
    np.testing.assert_allclose(sensor.information(DELTA), np.eye(2) / 0.34, rtol=1e-12)


def test_range_bearing_hand_values():
    sensor = make_pair_sensor("range_bearing", ModelConfig())
    np.testing.assert_allclose(sensor.h(DELTA), [5.0, 0.9272952180016122], rtol=1e-12)
    np.testing.assert_allclose(
        sensor.jacobian(DELTA),
        [[0.5970223141259935, 0.7960297521679913], [-0.15841584158415842, 0.1188118811881188]],
        rtol=1e-12,
    )
    # range: 0.3^2 + 0.01 * 25; bearing: 0.05^2 + 0
    np.testing.assert_allclose(sensor.noise_variances(DELTA), [0.34, 0.0025], rtol=1e-12)
    np.testing.assert_allclose(
        sensor.information(DELTA),
        [[11.08657167405733, -6.130886821937873], [-6.130886821937873, 7.510221027926904]],
        rtol=1e-12,
    )


@pytest.mark.parametrize("name", SENSORS)
def test_information_is_HT_Rinv_H(name):
    sensor = make_pair_sensor(name, ModelConfig())
    rng = np.random.default_rng(0)
    delta = rng.normal(0, 5, (50, 2))
    H = sensor.jacobian(delta)
    expected = np.einsum("kmi,km,kmj->kij", H, 1.0 / sensor.noise_variances(delta), H)
    np.testing.assert_allclose(sensor.information(delta), expected, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("name", SENSORS)
def test_information_is_even_in_the_offset(name):
    """info(-Delta) = info(Delta): the planner counts a pair's two ordered measurements as
    twice one (planning/objective.py relies on it)."""
    sensor = make_pair_sensor(name, ModelConfig())
    delta = np.random.default_rng(1).normal(0, 4, (50, 2))
    np.testing.assert_allclose(sensor.information(-delta), sensor.information(delta), rtol=1e-14)


@pytest.mark.parametrize("name", SENSORS)
def test_jacobian_matches_central_differences_unsoftened(name):
    # With s = 0 the Jacobian is the exact derivative of h.
    sensor = make_pair_sensor(name, ModelConfig(softening=0.0))
    rng = np.random.default_rng(1)
    for delta in rng.uniform(-8, 8, (20, 2)):
        if np.linalg.norm(delta) < 0.5:
            continue
        eps = 1e-6
        numeric = np.stack(
            [
                sensor.residual(sensor.h(delta + eps * e), sensor.h(delta - eps * e)) / (2 * eps)
                for e in np.eye(2)
            ],
            axis=-1,
        )
        np.testing.assert_allclose(sensor.jacobian(delta), numeric, rtol=1e-6, atol=1e-8)


def test_softened_jacobian_stays_finite_at_zero_distance():
    sensor = make_pair_sensor("range_bearing", ModelConfig())
    info = sensor.information(np.zeros(2))
    assert np.all(np.isfinite(sensor.jacobian(np.zeros(2))))
    assert np.all(np.isfinite(info))
    # Softening only replaces d by d_s in the denominators: far away it changes little.
    far = np.array([30.0, 40.0])
    exact = make_pair_sensor("range_bearing", ModelConfig(softening=0.0)).jacobian(far)
    np.testing.assert_allclose(sensor.jacobian(far), exact, rtol=2e-4)


@given(st.floats(-50, 50, allow_nan=False))
@settings(max_examples=200, deadline=None)
def test_wrap_angle_range_and_equivalence(angle):
    wrapped = wrap_angle(np.array(angle))
    assert -np.pi < wrapped <= np.pi
    assert np.isclose(np.cos(wrapped), np.cos(angle), atol=1e-9)
    assert np.isclose(np.sin(wrapped), np.sin(angle), atol=1e-9)


def test_bearing_residual_is_wrapped():
    sensor = make_pair_sensor("range_bearing", ModelConfig())
    r = sensor.residual(np.array([5.0, np.pi - 0.01]), np.array([5.0, -np.pi + 0.01]))
    np.testing.assert_allclose(r, [0.0, -0.02], atol=1e-12)


def test_range_only_and_bearing_only_are_the_two_rows():
    full = make_pair_sensor("range_bearing", ModelConfig())
    r_only = make_pair_sensor("range_only", ModelConfig())
    b_only = make_pair_sensor("bearing_only", ModelConfig())
    assert isinstance(r_only, RangeBearing) and r_only.dim == 1 and b_only.dim == 1
    np.testing.assert_allclose(
        r_only.information(DELTA) + b_only.information(DELTA), full.information(DELTA)
    )


def test_motion_models():
    rw = random_walk(0.5)
    np.testing.assert_array_equal(rw.A, np.eye(2))
    np.testing.assert_allclose(rw.Q, 0.25 * np.eye(2))
    cv = constant_velocity(0.5, dt=2.0)
    mean, cov = cv.predict(np.array([[1.0, 2.0, 0.5, -1.0]]), np.eye(4)[None])
    np.testing.assert_allclose(mean, [[2.0, 0.0, 0.5, -1.0]])
    # Q = q^2 [[dt^3/3, dt^2/2], [dt^2/2, dt]] per axis
    np.testing.assert_allclose(cv.Q[0, 0], 0.25 * 8 / 3)
    np.testing.assert_allclose(cv.Q[0, 2], 0.25 * 2)
    np.testing.assert_allclose(cv.Q[2, 2], 0.25 * 2)
    np.testing.assert_allclose(cov[0], cv.A @ cv.A.T + cv.Q)


def test_wrap_angle_maps_onto_minus_pi_exclusive_to_pi_inclusive():
    angles = np.array([-np.pi, np.pi, 3 * np.pi, -3 * np.pi, 0.5, -0.5 - 2 * np.pi])
    np.testing.assert_allclose(wrap_angle(angles), [np.pi, np.pi, np.pi, np.pi, 0.5, -0.5])
    assert np.all(wrap_angle(np.linspace(-20, 20, 1001)) > -np.pi)


def test_bearing_noise_grows_with_distance_when_asked_to():
    model = ModelConfig(range_bearing={"bearing_std0": 0.05, "bearing_alpha": 1e-3})
    sensor = make_pair_sensor("range_bearing", model)
    variances = sensor.noise_variances(np.array([[6.0, 8.0]]))  # d = 10 m
    np.testing.assert_allclose(variances, [[0.3**2 + 0.01 * 100, 0.05**2 + 1e-3 * 100]])
