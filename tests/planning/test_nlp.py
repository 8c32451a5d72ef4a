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


def test_bounded_nlp_respects_the_bound_and_reaches_the_exhaustive_optimum():
    gaps = []
    for seed in range(8):
        rng = np.random.default_rng(seed)
        problem = random_problem(rng, 1 + seed % 3, 2)
        nlp = plan(problem, "nlp-bounded", initial_guess="greedy")
        exhaustive = plan(problem, "exhaustive")
        assert nlp.status is PlanStatus.SOLVED
        assert np.all(np.linalg.norm(nlp.controls, axis=1) <= problem.magnitude * (1 + 1e-6))
        gaps.append(nlp.objective / exhaustive.objective)
    assert max(gaps) < 1.01  # within 1 % of, or better than, the discrete optimum
    assert np.mean(gaps) <= 1.0 + 1e-3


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
