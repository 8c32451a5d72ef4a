"""The planning objective: the golden values, and agreement with the EKF's own update."""

import json
from pathlib import Path

import numpy as np
import pytest
from problems import random_problem

from safetrack.config import ModelConfig, load_problem
from safetrack.planning.reference import ekf_objective

GOLDEN = Path(__file__).parents[1] / "data" / "golden"
GOLDEN_CASES = sorted(p.stem for p in GOLDEN.glob("plan-?.json"))


def test_golden_files_are_present():
    assert len(GOLDEN_CASES) == 4


@pytest.mark.parametrize("case", GOLDEN_CASES)
def test_zero_input_objective_matches_golden(case):
    problem = load_problem(GOLDEN / f"{case}.json")
    expected = json.loads((GOLDEN / f"{case}.expected.json").read_text())
    value = problem.objective()(problem.belief.robot_mean[None])[0]
    assert value == pytest.approx(expected["zero_input_objective"], rel=1e-9)


MODELS = {
    "default": ModelConfig(),
    "constant_velocity": ModelConfig(target_model="constant_velocity"),
    "range_bearing_between_robots": ModelConfig(robot_sensor="range_bearing"),
    "bearing_only_targets": ModelConfig(target_sensor="bearing_only"),
    "sensing_range_and_no_gps": ModelConfig(sensing_range=6.0, gps_denied=[0]),
}


@pytest.mark.parametrize("name", list(MODELS))
def test_information_form_equals_joseph_form_ekf(name):
    rng = np.random.default_rng(11)
    for n, m in [(1, 1), (2, 3), (4, 2)]:
        problem = random_problem(rng, n, m, model=MODELS[name])
        for _ in range(5):
            q = problem.belief.robot_mean + rng.uniform(-1.5, 1.5, (n, 2))
            values = problem.objective().evaluate(q[None])
            ekf = ekf_objective(problem.belief, problem.model, q)
            assert values.trace_robots[0] == pytest.approx(ekf.trace_robots[0], rel=1e-9)
            assert values.trace_targets[0] == pytest.approx(ekf.trace_targets[0], rel=1e-9)
            assert values.total[0] == pytest.approx(ekf.total[0], rel=1e-9)


def test_batched_evaluation_equals_one_at_a_time():
    rng = np.random.default_rng(5)
    problem = random_problem(rng, 5, 4, model=ModelConfig(sensing_range=7.0))
    objective = problem.objective()
    q = problem.belief.robot_mean + rng.uniform(-2, 2, (30, 5, 2))
    batched = objective.evaluate(q)
    single = np.array([objective.evaluate(q[k : k + 1]).total[0] for k in range(30)])
    np.testing.assert_allclose(batched.total, single, rtol=1e-13)


def test_weights_scale_the_two_traces():
    rng = np.random.default_rng(6)
    problem = random_problem(rng, 3, 3)
    q = problem.belief.robot_mean[None]
    base = problem.objective().evaluate(q)
    weighted = problem.objective().__class__(problem.belief, problem.model, (2.0, 0.5)).evaluate(q)
    assert weighted.total[0] == pytest.approx(
        2.0 * base.trace_robots[0] + 0.5 * base.trace_targets[0], rel=1e-14
    )


def test_position_independent_robot_block_is_computed_once():
    rng = np.random.default_rng(7)
    model = ModelConfig(relative={"std0": 0.3, "alpha": 0.0})
    problem = random_problem(rng, 4, 2, model=model)
    objective = problem.objective()
    q = problem.belief.robot_mean + rng.uniform(-3, 3, (6, 4, 2))
    # alpha = 0: the relative sensor's information does not depend on the positions.
    cached = objective.robot_traces(q)
    direct = objective.trace_inverse(objective.robot_information(q))
    np.testing.assert_allclose(cached, direct, rtol=1e-12)
    assert np.ptp(direct) < 1e-12 * direct[0]
