"""Sense before moving (reference 1) and GPS-limited operation (reference 8) in the closed loop."""

import numpy as np
import pytest

from safetrack.config import load_scenario
from safetrack.estimation import make_estimator
from safetrack.models import SystemModel
from safetrack.planning import PlanningProblem, get_planner
from safetrack.planning.candidates import closed_loop_inputs
from safetrack.sim.loop import initial_belief, run_scenario
from safetrack.sim.world import World

OUTAGE, FAULT = slice(15, 36), slice(20, 31)  # gps-denied-n5m5's windows, as array rows


def per_robot_errors(result) -> np.ndarray:
    return np.sum((result.est_robots - result.true_robots) ** 2, axis=-1)  # (T+1, N)


def test_the_first_plan_sees_the_posterior_of_a_measurement_at_t0():
    """Replayed by hand: the same Generator, the prior, one measurement, one update."""
    scenario = load_scenario("paper-n4m5", steps=1)
    result = run_scenario(scenario)
    rng = np.random.default_rng(scenario.seed)
    model = SystemModel.from_config(scenario.model, scenario.dt)
    world = World(scenario, model, rng)
    prior = initial_belief(scenario, model, world, rng)
    posterior = make_estimator(model).update(prior, world.measure(rng))
    np.testing.assert_array_equal(result.est_robots[0], prior.robot_mean)  # row 0: prior
    np.testing.assert_array_equal(result.posterior0.robot_mean, posterior.robot_mean)
    np.testing.assert_array_equal(result.posterior0.target_cov, posterior.target_cov)
    assert np.trace(posterior.robot_cov) < 0.1 * np.trace(prior.robot_cov)
    candidates = closed_loop_inputs(scenario.planner.candidates, scenario.robots.u_max)
    problem = PlanningProblem(posterior, model, scenario.planner, candidates, scenario.seed)
    plan = get_planner(scenario.planner).plan(problem, np.random.default_rng(0))
    np.testing.assert_array_equal(result.u_des[0], plan.controls)
    assert result.metrics[0]["gps_fixes"] == 4


def test_sensing_first_can_be_switched_off_for_ablations():
    scenario = load_scenario("paper-n4m5", steps=1)
    bare = run_scenario(scenario.model_copy(update={"sense_before_moving": False}))
    sensed = run_scenario(scenario)
    assert bare.metrics[0] == {**sensed.metrics[0], "gps_fixes": 0}
    np.testing.assert_array_equal(bare.posterior0.robot_cov, bare.robot_cov[0])
    assert bare.metrics[1]["min_dist_true"] < 2.0 < 3.0 <= sensed.metrics[1]["min_dist_true"]


def test_outages_remove_fixes_and_faults_bias_them_without_changing_the_draws():
    plain = load_scenario("paper-n5m5")
    limited = load_scenario("gps-denied-n5m5")
    model = SystemModel.from_config(plain.model)
    worlds = [World(s, model, np.random.default_rng(0)) for s in (plain, limited)]
    rngs = [np.random.default_rng(1), np.random.default_rng(1)]
    for step in range(40):
        za, zb = (w.measure(r) for w, r in zip(worlds, rngs, strict=True))
        out = {0, 1} if 15 <= step <= 35 else set()
        assert set(np.flatnonzero(~zb.gps_valid)) == out
        bias = np.zeros((5, 2))
        if 20 <= step <= 30:
            bias[3] = [8.0, 0.0]
        np.testing.assert_array_equal(zb.gps, za.gps + bias)
        np.testing.assert_array_equal(zb.robots, za.robots)
        np.testing.assert_array_equal(zb.targets, za.targets)
        for world, rng in zip(worlds, rngs, strict=True):
            world.step(np.zeros((5, 2)), rng)


@pytest.fixture(scope="module")
def gps_runs():
    """gps-denied-n5m5 with its gate, without it, and without its windows (nominal)."""
    scenario = load_scenario("gps-denied-n5m5")
    gps = scenario.gps
    variants = {
        "gated": scenario,
        "open": scenario.model_copy(update={"gps": gps.model_copy(update={"gate": None})}),
        "nominal": scenario.model_copy(
            update={"gps": gps.model_copy(update={"outages": [], "faults": []})}
        ),
    }
    return {name: run_scenario(s) for name, s in variants.items()}


def test_denied_robots_stay_localised_through_their_peers(gps_runs):
    gated, nominal = per_robot_errors(gps_runs["gated"]), per_robot_errors(gps_runs["nominal"])
    fixes = [row["gps_fixes"] for row in gps_runs["gated"].metrics]
    assert all(fixes[t] <= 3 for t in range(15, 36)) and fixes[14] == fixes[36] == 5
    for robot in (0, 1):
        assert gated[OUTAGE, robot].mean() <= 5 * nominal[1:, robot].mean()
        assert gated[OUTAGE, robot].max() < 1.0  # m^2: never lost


def test_the_gate_rejects_the_spoofed_fixes_and_keeps_the_robot_near_nominal(gps_runs):
    gated, open_ = per_robot_errors(gps_runs["gated"]), per_robot_errors(gps_runs["open"])
    nominal = per_robot_errors(gps_runs["nominal"])[1:, 3].mean()
    rejected = [row["gps_rejected"] for row in gps_runs["gated"].metrics]
    assert sum(rejected[20:31]) >= 9  # one reset (reset_after = 5) re-admits a fix
    assert sum(rejected[:20]) == 0
    assert gated[FAULT, 3].mean() <= 2 * nominal
    assert open_[FAULT, 3].mean() > 5 * nominal  # without the gate the bias pulls it away
    assert sum(row["gps_rejected"] for row in gps_runs["open"].metrics) == 0


def test_gps_outputs(gps_runs, tmp_path):
    from safetrack.sim.output import write_run

    write_run(gps_runs["gated"], tmp_path, animation=False)
    data = np.load(tmp_path / "trajectory.npz")
    np.testing.assert_allclose(data["sq_err_per_robot"], per_robot_errors(gps_runs["gated"]))
    np.testing.assert_allclose(
        data["sq_err_per_robot"].sum(axis=1),
        [row["sq_err_robots"] for row in gps_runs["gated"].metrics],
    )
    assert not data["gps_used"][20:36, :2].any() and data["gps_used"][14].all()
    assert data["posterior0_robot_cov"].shape == (10, 10)


def test_fig2_shades_each_gps_window_and_the_map_rings_robots_without_a_fix(gps_runs):
    import matplotlib.pyplot as plt

    from safetrack.viz.plots import draw_map, fig2_column, gps_windows

    result = gps_runs["gated"]
    s = result.scenario
    fig, axes = plt.subplots(4, 1)
    fig2_column(axes, result.metrics, s.safety.eps, s.safety.d_min, windows=gps_windows(s))
    for ax in axes:
        spans = sorted((p.get_x(), p.get_x() + p.get_width()) for p in ax.patches)
        assert spans == [(14.5, 35.5), (19.5, 30.5)]
    plt.close(fig)
    fig, ax = plt.subplots()
    draw_map(ax, result, 25)
    ring = [c for c in ax.collections if c.get_label() == "no GPS fix used"]
    np.testing.assert_allclose(ring[0].get_offsets(), result.true_robots[25, :2])
    plt.close(fig)
