"""Planners: greedy against the golden answers and the exhaustive optimum; random; limits."""

import json
from pathlib import Path

import numpy as np
import pytest
from problems import MODEL_VARIANTS, RANGE_LIMITED, random_problem, spread

from safetrack.errors import PlanningError
from safetrack.planning import get_planner, load_problem
from safetrack.planning.greedy import GreedyPlanner

GOLDEN = Path(__file__).parents[1] / "data" / "golden"
GOLDEN_CASES = sorted(p.stem for p in GOLDEN.glob("plan-?.json"))


def plan(problem, kind=None, seed=0, **options):
    config = problem.planner if kind is None else problem.planner.model_copy(update={"kind": kind})
    return get_planner(config, **options).plan(problem, np.random.default_rng(seed))


@pytest.mark.parametrize("case", GOLDEN_CASES)
def test_greedy_matches_golden(case):
    problem = load_problem(GOLDEN / f"{case}.json")
    expected = json.loads((GOLDEN / f"{case}.expected.json").read_text())
    result = plan(problem)
    np.testing.assert_allclose(result.controls, expected["greedy"]["controls"], atol=1e-12)
    for key in ("objective", "trace_robots", "trace_targets"):
        assert getattr(result, key) == pytest.approx(expected["greedy"][key], rel=1e-9)
    n, c = problem.belief.n_robots, problem.candidates.shape[0]
    assert result.evaluations == n * c


WITH_EXHAUSTIVE = [
    case
    for case in GOLDEN_CASES
    if "exhaustive" in json.loads((GOLDEN / f"{case}.expected.json").read_text())
]


def test_golden_cases_with_exhaustive_answers():
    assert WITH_EXHAUSTIVE == ["plan-1", "plan-2", "plan-3"]


@pytest.mark.parametrize("case", WITH_EXHAUSTIVE)
def test_exhaustive_matches_golden(case):
    problem = load_problem(GOLDEN / f"{case}.json")
    expected = json.loads((GOLDEN / f"{case}.expected.json").read_text())
    result = plan(problem, "exhaustive")
    np.testing.assert_allclose(result.controls, expected["exhaustive"]["controls"], atol=1e-12)
    assert result.objective == pytest.approx(expected["exhaustive"]["objective"], rel=1e-9)


def test_greedy_objective_is_f_at_its_controls():
    rng = np.random.default_rng(1)
    problem = random_problem(rng, 4, 3)
    result = plan(problem)
    f = problem.objective()(problem.belief.robot_mean[None] + result.controls[None])[0]
    assert result.objective == pytest.approx(f, rel=1e-12)


GREEDY_VARIANTS = [
    *[(name, {}) for name in MODEL_VARIANTS],
    ("default", {"isotropic": True}),  # the N x N robot block
    ("sensing_range_and_no_gps", {"isotropic": True}),
    ("default", {"include_zero": False}),
    ("default", {"isotropic": True, "headings": 16}),
    ("default", {"weights": (0.3, 2.0)}),
]


@pytest.mark.parametrize(("name", "options"), GREEDY_VARIANTS)
def test_batched_and_one_at_a_time_greedy_decide_the_same(name, options):
    """The batched greedy against Algorithm 1 as written (every candidate's f from the
    EKF's own covariance update): the same controls and f to 1e-12 relative."""
    for seed in range(6):
        rng = np.random.default_rng(seed)
        problem = random_problem(rng, 5, 4, model=MODEL_VARIANTS[name], **options)
        batched = plan(problem)
        baseline = get_planner(problem.planner, batched=False).plan(problem, rng)
        assert isinstance(get_planner(problem.planner), GreedyPlanner)
        np.testing.assert_array_equal(batched.controls, baseline.controls)
        assert batched.objective == pytest.approx(baseline.objective, rel=1e-12)
        assert batched.trace_robots == pytest.approx(baseline.trace_robots, rel=1e-12)
        assert batched.trace_targets == pytest.approx(baseline.trace_targets, rel=1e-12)
        n, c = problem.belief.n_robots, problem.candidates.shape[0]
        assert batched.evaluations == baseline.evaluations == n * c
        assert batched.planner == baseline.planner == "greedy"


def test_a_tie_goes_to_the_first_candidate():
    """One robot on a target with an isotropic prior: candidates (1, 0) and (-1, 0) give
    the same f exactly; both forms of greedy keep the first."""
    problem = random_problem(np.random.default_rng(0), 1, 1, headings=2, include_zero=False)
    belief = problem.belief
    belief = type(belief)(np.zeros((1, 2)), np.eye(2), np.zeros((1, 2)), 5 * np.eye(2)[None])
    problem = type(problem)(**{**problem.__dict__, "belief": belief})
    f = problem.objective()(problem.candidates[:, None, :])
    assert f[0] == f[1]  # the premise: an exact tie
    for batched in (True, False):
        result = get_planner(problem.planner, batched=batched).plan(
            problem, np.random.default_rng(0)
        )
        np.testing.assert_array_equal(result.controls, problem.candidates[:1])


def greedy_from(problem, forced: dict, last: int, order=None):
    """Algorithm 1 written out with the objective: robots before robot i in ``order``
    (default: index order) at their choice, the others at their estimates; forced rounds
    apply their candidate."""
    U, xhat = problem.candidates, problem.belief.robot_mean
    f = problem.objective()
    q, chosen = xhat.copy(), []
    for i in (range(xhat.shape[0]) if order is None else order)[: last + 1]:
        if i in forced:
            k = forced[i]
        else:
            trial = np.repeat(q[None], len(U), axis=0)
            trial[:, i] = xhat[i] + U
            k = int(np.argmin(f(trial)))  # argmin: the first of equal values
        chosen.append(k)
        q[i] = xhat[i] + U[k]
    return np.array(chosen), q


@pytest.mark.parametrize("name", ["default", "sensing_range_and_no_gps", "gps_std_2"])
def test_rounds_with_fixed_choices_and_an_early_stop(name):
    """GreedyPlanner.rounds (team mode's distributed greedy): rounds given from elsewhere
    are applied, later rounds respond to them, ``last`` stops early; f is the objective's
    at the configuration reached."""
    planner = GreedyPlanner(random_problem(np.random.default_rng(0), 1, 1).planner)
    for seed in range(4):
        problem = random_problem(np.random.default_rng(seed), 5, 3, model=MODEL_VARIANTS[name])
        full, _ = planner.rounds(problem)
        same, values = planner.rounds(problem, fixed={0: int(full[0]), 1: int(full[1])})
        np.testing.assert_array_equal(same, full)
        other = (int(full[0]) + 3) % len(problem.candidates)  # not greedy's choice
        for fixed, last in (({0: other}, 4), ({0: other, 2: 1}, 3), ({}, 2)):
            chosen, values = planner.rounds(problem, fixed=fixed, last=last)
            expected, q = greedy_from(problem, fixed, last)
            np.testing.assert_array_equal(chosen[: last + 1], expected)
            assert np.all(chosen[last + 1 :] == -1)  # no round
            f = problem.objective().evaluate(q[None])
            assert values.total[0] == pytest.approx(f.total[0], rel=1e-12)
            assert values.trace_robots[0] == pytest.approx(f.trace_robots[0], rel=1e-12)


def greedy_and_exhaustive(n_problems=200):
    """(greedy, exhaustive, problem) for random problems with N <= 3, 9 candidates."""
    for seed in range(n_problems):
        rng = np.random.default_rng(1000 + seed)
        n = 1 + seed % 3
        problem = random_problem(rng, n, int(rng.integers(1, 4)))
        yield plan(problem), plan(problem, "exhaustive"), problem


def test_greedy_against_exhaustive_on_small_problems():
    ratios = []
    for greedy, exhaustive, problem in greedy_and_exhaustive():
        objective = problem.objective()
        xhat = problem.belief.robot_mean
        zero = objective(xhat[None])[0]
        first_robot_alone = objective(
            xhat[None]
            + np.pad(problem.candidates[:, None, :], ((0, 0), (0, xhat.shape[0] - 1), (0, 0)))
        )
        assert exhaustive.objective <= greedy.objective * (1 + 1e-12)
        assert greedy.objective <= zero * (1 + 1e-12)  # the zero input is always a candidate
        assert greedy.objective <= first_robot_alone.min() * (1 + 1e-12)  # greedy's 1st round
        if xhat.shape[0] == 1:
            assert greedy.objective == pytest.approx(exhaustive.objective, rel=1e-12)
        ratios.append(greedy.objective / exhaustive.objective)
    ratios = np.array(ratios)
    assert ratios.mean() < 1.01  # within a few percent on average
    assert ratios.max() < 1.10  # and in the worst case (`safetrack bench --sections gap`)


def test_random_is_seeded_and_uses_the_candidates():
    rng = np.random.default_rng(2)
    problem = random_problem(rng, 6, 2)
    a, b = plan(problem, "random", seed=3), plan(problem, "random", seed=3)
    np.testing.assert_array_equal(a.controls, b.controls)
    assert not np.array_equal(a.controls, plan(problem, "random", seed=4).controls)
    for u in a.controls:
        assert np.min(np.linalg.norm(problem.candidates - u, axis=1)) == 0.0


def test_exhaustive_refuses_too_large_a_search():
    rng = np.random.default_rng(3)
    problem = random_problem(rng, 8, 2, kind="exhaustive")
    with pytest.raises(PlanningError, match=r"planner\.max_evaluations: .*9\^8 = 43046721"):
        plan(problem)


@pytest.mark.parametrize("isotropic", [False, True])
@pytest.mark.parametrize("name", list(RANGE_LIMITED))
def test_range_limited_rounds_equal_whole_rounds(name, isotropic):
    """Reference 7.4: with a finite sensing range a round computes only the pairs and
    targets robot i's candidates can change (Woodbury on the robot block); the choices
    equal the whole rounds' and f agrees to 1e-12, on every model variant, also with
    fixed rounds, an early stop and another order. Robots spread over 16 m with a 4 m
    range: most pairs are out of range, some in."""
    config = random_problem(np.random.default_rng(0), 1, 1).planner
    local, whole = GreedyPlanner(config, local=True), GreedyPlanner(config, local=False)
    for seed in range(6):
        rng = np.random.default_rng(seed)
        problem = random_problem(rng, 9, 7, model=RANGE_LIMITED[name], isotropic=isotropic)
        problem = spread(problem, rng, 16.0)
        order = rng.permutation(9)
        for kwargs in ({}, {"fixed": {3: 2, 5: 0}}, {"last": 4}, {"order": order, "last": 6}):
            expected, values = whole.rounds(problem, **kwargs)
            chosen, got = local.rounds(problem, **kwargs)
            np.testing.assert_array_equal(chosen, expected)
            for part in ("total", "trace_robots", "trace_targets"):
                assert getattr(got, part)[0] == pytest.approx(getattr(values, part)[0], rel=1e-12)
        moved = [i for i in range(9) if not np.array_equal(problem.candidates[expected[i]], [0, 0])]
        assert moved  # the premise: the rounds decide something
    expected, _ = greedy_from(problem, {}, 6, order)
    np.testing.assert_array_equal(chosen[order[:7]], expected)
