"""The quadrotor backend: RotorPy Hummingbirds tracking displacements; unicycle targets."""

import numpy as np
import pytest

from safetrack.config import TargetMotionConfig, load_scenario
from safetrack.sim.loop import run_scenario
from safetrack.sim.metrics import TIMING_COLUMNS
from safetrack.sim.output import write_run
from safetrack.sim.quadrotor import QuadrotorRobots, UnicycleTargets
from safetrack.sim.world import TargetTrajectories

SCENARIO = load_scenario("paper-n4m5", backend="quadrotor")


def test_a_drone_takes_off_and_follows_a_commanded_displacement():
    drone = QuadrotorRobots(np.array([[0.5, -0.5]]), SCENARIO)
    rng = np.random.default_rng(0)
    for _ in range(3):  # take-off (2 s) and settle
        drone.advance(np.zeros((1, 2)), rng)
    assert drone.positions_3d()[0, 2] == pytest.approx(SCENARIO.quadrotor.altitude, abs=0.02)
    for u in ([1.0, 0.0], [0.0, -0.7], [-0.6, 0.6]):
        start = drone.positions.copy()
        drone.advance(np.array([u]), rng)
        # Within 10 cm of start + u at the end of the 1 s step, and at altitude.
        assert np.linalg.norm(drone.positions - (start + u)) < 0.10
        assert drone.positions_3d()[0, 2] == pytest.approx(SCENARIO.quadrotor.altitude, abs=0.05)
    assert drone.step_metrics()["tracking_error_max"] < 0.10


def test_unicycle_targets_respect_their_limits_and_follow_the_reference():
    motion = TargetMotionConfig(kind="constant_velocity", velocities=[[0.5, 0.0], [0.0, 0.4]])
    reference = TargetTrajectories(np.zeros((2, 2)), motion)
    targets = UnicycleTargets(reference, SCENARIO.quadrotor, dt=1.0)
    rng = np.random.default_rng(0)
    previous = targets.positions.copy()
    for _ in range(20):
        positions = targets.advance(rng).copy()
        assert np.all(np.linalg.norm(positions - previous, axis=1) <= 1.0 + 1e-9)
        previous = positions
    np.testing.assert_allclose(positions, reference.positions, atol=0.5)


def test_quadrotor_runs_are_deterministic():
    runs = [
        run_scenario(load_scenario("paper-n4m5", backend="quadrotor", steps=2)) for _ in range(2)
    ]
    for a, b in zip(runs[0].metrics, runs[1].metrics, strict=True):
        assert {k: v for k, v in a.items() if k not in TIMING_COLUMNS} == {
            k: v for k, v in b.items() if k not in TIMING_COLUMNS
        }
    np.testing.assert_array_equal(
        runs[0].backend_metrics["positions_3d"], runs[1].backend_metrics["positions_3d"]
    )


@pytest.mark.parametrize("name", ["paper-n4m5", "paper-n5m5", "paper-n6m5"])
def test_short_quadrotor_run_of_each_paper_setting(name, tmp_path):
    result = run_scenario(load_scenario(name, backend="quadrotor", steps=3))
    write_run(result, tmp_path, animation=False)
    header = (tmp_path / "metrics.csv").read_text().splitlines()[0].split(",")
    assert {"tracking_error_max", "altitude_min", "altitude_max"} <= set(header)
    assert (tmp_path / "figures" / "view3d.png").stat().st_size > 1000
    assert np.load(tmp_path / "trajectory.npz")["positions_3d"].shape[0] == 4
    rows = result.metrics
    assert all(row["lambda2_true"] > 0 for row in rows[1:])
    # Sensing before moving keeps the first steps apart on the drones too.
    assert min(row["min_dist_true"] for row in rows[1:]) >= result.scenario.safety.d_min - 0.5
    assert rows[-1]["sq_err_targets"] < 1e-2 * rows[0]["sq_err_targets"]
    assert rows[-1]["altitude_min"] > 1.5  # climbing to 2 m during the first 2 s
    assert result.backend_metrics["positions_3d"].shape == (4, result.true_robots.shape[1], 3)


def test_fixed_step_rk4_follows_rotorpys_adaptive_integrator():
    """The same drones, controller and noise, integrated by RK4 and by RotorPy's own
    solve_ivp(RK45): the flights agree to well under a centimetre."""
    flights = {}
    for integrator in ("rk4", "rk45"):
        scenario = load_scenario("paper-n4m5", backend="quadrotor", steps=2)
        quad = scenario.quadrotor.model_copy(update={"integrator": integrator})
        result = run_scenario(scenario.model_copy(update={"quadrotor": quad}))
        flights[integrator] = result.backend_metrics["positions_3d"]
    assert np.abs(flights["rk4"] - flights["rk45"]).max() < 1e-3
    assert flights["rk4"][-1, :, 2].min() > 1.0  # and both are flying


def test_rk4_integrates_a_linear_ode_to_fourth_order():
    from safetrack.sim.quadrotor import rk4

    A = np.array([[0.0, 1.0], [-4.0, -0.4]])  # a damped oscillator
    s0 = np.array([1.0, 0.0])
    values, vectors = np.linalg.eig(A)
    exact = (vectors @ np.diag(np.exp(values)) @ np.linalg.inv(vectors)).real @ s0
    errors = [np.abs(rk4(lambda s: A @ s, s0, 1.0, k) - exact).max() for k in (10, 20)]
    assert 14 < errors[0] / errors[1] < 18  # halving the step divides the error by ~16


def test_worker_processes_fly_the_same_drones_and_are_stopped():
    """quadrotor.workers = 2: the drones flown by two spawned processes give the flights
    of one process (each drone's noise is its own stream), and no process is left."""
    import multiprocessing

    runs = []
    for workers in (1, 2):
        scenario = load_scenario("paper-n5m5", backend="quadrotor", steps=2)
        quad = scenario.quadrotor.model_copy(update={"workers": workers})
        runs.append(run_scenario(scenario.model_copy(update={"quadrotor": quad})))
    np.testing.assert_array_equal(
        runs[0].backend_metrics["positions_3d"], runs[1].backend_metrics["positions_3d"]
    )
    np.testing.assert_array_equal(runs[0].u, runs[1].u)
    assert not [p for p in multiprocessing.active_children() if p.name.startswith("safetrack")]
