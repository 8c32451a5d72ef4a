"""The NLP baselines with Pydrake: gradients, bounds, solvers, and greedy's gap to them."""

import numpy as np
import pytest
from problems import random_problem

from safetrack.planning import PlanStatus, get_planner
from safetrack.planning.nlp import _autodiff_trace_inverse


def plan(problem, kind, seed=0, **update):
    config = problem.planner.model_copy(update={"kind": kind, **update})
    return get_planner(config).plan(problem, np.random.default_rng(seed))


def test_autodiff_objective_gradient_matches_finite_differences():
    from pydrake.autodiffutils import InitializeAutoDiff

    rng = np.random.default_rng(0)
    problem = random_problem(rng, 3, 2)
    objective = problem.objective(trace_inverse=_autodiff_trace_inverse)
    q = problem.belief.robot_mean + rng.uniform(-1, 1, (3, 2))
    value = objective.evaluate(InitializeAutoDiff(q.ravel()).reshape(1, 3, 2)).total[0]
    gradient = value.derivatives()
    assert value.value() == pytest.approx(problem.objective()(q[None])[0], rel=1e-12)
    h = 1e-6
    numeric = np.array(
        [
            (
                problem.objective()((q.ravel() + h * e).reshape(1, 3, 2))[0]
                - problem.objective()((q.ravel() - h * e).reshape(1, 3, 2))[0]
            )
            / (2 * h)
            for e in np.eye(6)
        ]
    )
    np.testing.assert_allclose(gradient, numeric, rtol=1e-5, atol=1e-9)


# Random problems (tests/problems.py, N = 2-3, M = 2) on which greedy is not optimal.
GREEDY_SUBOPTIMAL = (6, 10, 11, 12, 33, 43, 46)


def test_bounded_nlp_moves_and_improves_where_greedy_is_not_optimal():
    """The continuous bounded problem contains every candidate, so its optimum is at or
    below the discrete one. From the zero input (not the answer) the solver must move and
    reach the exhaustive optimum (within 1 %; below it on average); from greedy's answer
    it must improve on it: an NLP that returned its start would fail both."""
    zero_gaps = []
    for seed in GREEDY_SUBOPTIMAL:
        problem = random_problem(np.random.default_rng(seed), 2 + seed % 2, 2)
        greedy, exhaustive = plan(problem, "greedy"), plan(problem, "exhaustive")
        assert greedy.objective > exhaustive.objective * (1 + 1e-6)  # the premise
        f_zero = problem.objective()(problem.belief.robot_mean[None])[0]
        for start in ("zero", "greedy"):
            nlp = plan(problem, "nlp-bounded", initial_guess=start)
            assert nlp.status is PlanStatus.SOLVED
            assert np.all(np.linalg.norm(nlp.controls, axis=1) <= problem.magnitude * (1 + 1e-6))
            assert nlp.objective <= exhaustive.objective * 1.01
            if start == "zero":
                assert np.abs(nlp.controls).max() > 0.5 and nlp.objective < f_zero
                zero_gaps.append(nlp.objective / exhaustive.objective)
            else:
                assert nlp.objective < greedy.objective * (1 - 1e-4)
    assert np.mean(zero_gaps) < 1 - 1e-3  # measured 0.996


def test_unbounded_nlp_is_not_worse_than_greedy_on_average():
    ratios = []
    for seed in range(6):
        rng = np.random.default_rng(100 + seed)
        problem = random_problem(rng, 4, 3)
        ratios.append(plan(problem, "nlp").objective / plan(problem, "greedy").objective)
    assert np.mean(ratios) < 1.0


def test_snopt_and_ipopt_agree_on_a_smooth_problem():
    rng = np.random.default_rng(7)
    problem = random_problem(rng, 2, 2)
    snopt = plan(problem, "nlp-bounded", solver="snopt")
    ipopt = plan(problem, "nlp-bounded", solver="ipopt")
    assert snopt.status is PlanStatus.SOLVED and ipopt.status is PlanStatus.SOLVED
    assert snopt.objective == pytest.approx(ipopt.objective, rel=1e-6)
    np.testing.assert_allclose(snopt.controls, ipopt.controls, atol=1e-3)


def test_nlp_result_reports_the_shared_objective():
    rng = np.random.default_rng(8)
    problem = random_problem(rng, 3, 3)
    result = plan(problem, "nlp")
    f = problem.objective()((problem.belief.robot_mean + result.controls)[None])[0]
    assert result.objective == pytest.approx(f, rel=1e-12)
    assert result.evaluations > 0 and result.time_ms > 0


def test_nlp_with_a_finite_sensing_range():
    """The automatic-differentiation objective masks out-of-range pairs by their values:
    its f equals the float objective's at the solver's answer."""
    from safetrack.config import ModelConfig

    model = ModelConfig(sensing_range=4.0)
    problem = random_problem(np.random.default_rng(5), 3, 3, model=model)
    result = plan(problem, "nlp-bounded")
    f = problem.objective()((problem.belief.robot_mean + result.controls)[None])[0]
    assert result.status is PlanStatus.SOLVED
    assert result.objective == pytest.approx(f, rel=1e-12)
    assert result.objective < problem.objective()(problem.belief.robot_mean[None])[0]
