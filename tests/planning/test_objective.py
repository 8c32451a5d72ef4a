"""The planning objective: the golden values, and agreement with the EKF's own update."""

import json
from pathlib import Path

import numpy as np
import pytest
from problems import MODEL_VARIANTS, random_problem, random_spd

from safetrack.config import ModelConfig
from safetrack.estimation.belief import Belief
from safetrack.models import SystemModel
from safetrack.planning import kernels, load_problem
from safetrack.planning.objective import Objective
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


@pytest.mark.parametrize("name", list(MODEL_VARIANTS))
def test_information_form_equals_joseph_form_ekf(name):
    rng = np.random.default_rng(11)
    for n, m in [(1, 1), (2, 3), (4, 2)]:
        problem = random_problem(rng, n, m, model=MODEL_VARIANTS[name])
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
    direct = objective.trace_of(objective.robot_information(q))
    np.testing.assert_allclose(cached, direct, rtol=1e-12)
    assert np.ptp(direct) < 1e-12 * direct[0]


def test_isotropic_robot_block_is_reduced_with_the_same_values():
    """P_R = A (x) I2 and the relative sensor: the N x N reduction gives the 2N x 2N values."""
    rng = np.random.default_rng(8)
    problem = random_problem(rng, 5, 3)
    A = random_spd(rng, 5)
    belief = Belief(
        problem.belief.robot_mean,
        np.kron(A, np.eye(2)),
        problem.belief.target_mean,
        problem.belief.target_cov,
    )
    reduced = Objective(belief, problem.model)
    full = Objective(belief, problem.model, reduce_isotropic=False)
    assert reduced.block == 1 and full.block == 2
    assert Objective(problem.belief, problem.model).block == 2  # a general covariance
    q = belief.robot_mean + rng.uniform(-2, 2, (20, 5, 2))
    np.testing.assert_allclose(reduced.evaluate(q).total, full.evaluate(q).total, rtol=1e-12)
    ekf = ekf_objective(belief, problem.model, q[0])
    assert reduced.evaluate(q[:1]).trace_robots[0] == pytest.approx(ekf.trace_robots[0], rel=1e-9)


@pytest.mark.parametrize("form", kernels.BACKENDS)
@pytest.mark.parametrize("isotropic", [False, True])
@pytest.mark.parametrize("name", list(MODEL_VARIANTS))
def test_greedy_round_equals_evaluating_the_moved_configurations(name, isotropic, form):
    """One compiled greedy round (only robot i's pairs rebuilt per candidate) against f
    evaluated from scratch for each move, for the 2N x 2N and the N x N robot block: the
    same winner and traces, and the round leaves the winner's information behind; in both
    forms of the kernels."""
    previous = kernels.backend()
    kernels.use(form)
    try:
        check_greedy_rounds(name, isotropic)
    finally:
        kernels.use(previous)


def check_greedy_rounds(name, isotropic):
    rng = np.random.default_rng(12)
    for trial in range(4):
        problem = random_problem(rng, 5, 3, model=MODEL_VARIANTS[name], isotropic=isotropic)
        objective = problem.objective()
        assert objective.block == (1 if isotropic and problem.model.robot_sensor.isotropic else 2)
        q = problem.belief.robot_mean + rng.uniform(-2, 2, (5, 2))
        i = trial
        positions = np.concatenate([q[i] + rng.uniform(-3, 3, (7, 2)), q[i][None]])  # 7 + now
        moved_q = np.repeat(q[None], 7, axis=0)
        moved_q[:, i] = positions[:7]
        information = objective.target_pair_information(q)  # (N, M, 2, 2)
        posterior = objective.target_prior_information + information.sum(axis=0)
        moving = objective.fixed_robot_trace is None
        Lambda = objective.robot_information(q[None])[0]
        best, trace_robots, trace_targets = kernels.greedy_round(
            Lambda,
            posterior,
            i,
            objective.weights_between(positions[:, None, :], q[None]),
            objective.target_pair_information(positions[:, None, :])[:, 0],
            moving,
            objective.robot_trace_scale if moving else objective.fixed_robot_trace,
            objective.weight_robots,
            objective.weight_targets,
        )
        expected = objective.evaluate(moved_q)
        assert best == int(np.argmin(expected.total))
        assert trace_robots == pytest.approx(expected.trace_robots[best], rel=1e-12)
        assert trace_targets == pytest.approx(expected.trace_targets[best], rel=1e-12)
        won = moved_q[best]
        target_information = objective.target_pair_information(won).sum(axis=0)
        np.testing.assert_allclose(
            posterior - objective.target_prior_information,
            target_information,
            rtol=1e-12,
            atol=1e-12,
        )
        if moving:
            winner = objective.robot_information(won[None])[0]
            np.testing.assert_allclose(Lambda, winner, rtol=0, atol=1e-12 * np.abs(winner).max())


def test_closed_loop_keeps_the_robot_block_isotropic():
    from safetrack.config import load_scenario
    from safetrack.sim.loop import run_scenario

    result = run_scenario(load_scenario("paper-n4m5", steps=6))
    belief = Belief(
        result.est_robots[-1], result.robot_cov[-1], result.est_targets[-1], result.target_cov[-1]
    )
    model = SystemModel.from_config(result.scenario.model)
    assert Objective(belief, model).block == 1
