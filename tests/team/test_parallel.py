"""Colour-parallel planning (reference 7.4): proper colours bounded by the density, the
distributed rounds against Algorithm 1 in the colour order, and the fallback without a
sensing range."""

import numpy as np
import pytest
from problems import RANGE_LIMITED, n20, random_problem, spread

from safetrack.config import Scenario, WeightsConfig, load_scenario
from safetrack.estimation import planning_model
from safetrack.estimation.belief import Belief
from safetrack.models import SystemModel
from safetrack.planning import PlanningProblem
from safetrack.planning.candidates import closed_loop_inputs
from safetrack.planning.greedy import (
    GreedyPlanner,
    colour_order,
    colour_parallel,
    interaction_colours,
    interaction_distance,
)
from safetrack.team.launch import run_team


def target_only(problem):
    planner = problem.planner.model_copy(update={"weights": WeightsConfig(robots=0.0)})
    return PlanningProblem(problem.belief, problem.model, planner, problem.candidates)


def test_colours_are_proper_and_bounded_by_the_density_not_the_team_size():
    """Greedy colouring uses at most (largest number of interacting robots) + 1 colours,
    which at a fixed density does not grow with N."""
    rng = np.random.default_rng(0)
    for n in (10, 40, 160, 640):
        positions = rng.uniform(0, np.sqrt(180.0 * n), (n, 2))  # team-n20m20-range density
        colours = interaction_colours(positions, 28.0)
        gap = np.linalg.norm(positions[:, None] - positions[None], axis=-1)
        same = (colours[:, None] == colours[None]) & ~np.eye(n, dtype=bool)
        assert np.all(gap[same] > 28.0)  # no two interacting robots share a colour
        most_interacting = int(((gap <= 28.0).sum(axis=1) - 1).max())
        assert colours.max() + 1 <= most_interacting + 1
    assert colours.max() + 1 < 30 < n / 20
    assert interaction_colours(positions[:5], None).tolist() == [0, 1, 2, 3, 4]


@pytest.mark.parametrize("name", ["default", "constant_velocity", "bearing_only_targets"])
def test_parallel_is_algorithm_1_in_colour_order_on_the_target_part(name):
    """Robots of one colour share no target, so on f's target part colour-parallel greedy
    is exactly Algorithm 1 run centrally in the colour order: controls equal, f to 1e-12.
    (The robot part couples every robot through tr of a dense inverse; how often that
    changes a choice is measured by `safetrack bench --sections team-scale`.)"""
    config = random_problem(np.random.default_rng(0), 1, 1).planner
    planner = GreedyPlanner(config)
    for seed in range(12):
        rng = np.random.default_rng(seed)
        problem = spread(random_problem(rng, 14, 10, model=RANGE_LIMITED[name]), rng, 24.0)
        distance = interaction_distance(4.0, problem.candidates)
        assert distance == pytest.approx(2 * (4.0 + 1.5))
        colours = interaction_colours(problem.belief.robot_mean, distance)
        order = colour_order(colours)
        targets = target_only(problem)
        chosen, got_colours = colour_parallel(planner, targets)
        expected, values = planner.rounds(targets, order=order)
        np.testing.assert_array_equal(got_colours, colours)
        np.testing.assert_array_equal(chosen, expected)
        objective = targets.objective()
        f = objective.evaluate((problem.belief.robot_mean + problem.candidates[chosen])[None])
        assert f.total[0] == pytest.approx(values.total[0], rel=1e-12)
    assert colours.max() + 1 < 14


def planned_problem(result, t) -> PlanningProblem:
    """The problem every robot planned step t on (flood: all beliefs are the same)."""
    s = result.scenario
    belief = (
        result.posterior0
        if t == 1
        else Belief(  # row 0 holds the prior
            result.est_robots[t - 1],
            result.robot_cov[t - 1],
            result.est_targets[t - 1],
            result.target_cov[t - 1],
        )
    )
    model = planning_model(SystemModel.from_config(s.model, s.dt), result.gps_used[t - 1])
    return PlanningProblem(
        belief, model, s.planner, closed_loop_inputs(s.planner.candidates, s.robots.u_max)
    )


@pytest.mark.parametrize("robot_weight", [0.0, 1.0])
def test_distributed_parallel_planning_equals_its_reference(robot_weight):
    """The robots, each deciding in its colour's sub-round with the choices it received
    over the radio, choose what colour_parallel computes in one place; with the targets
    alone that is Algorithm 1 in the colour order. Fewer planning sub-rounds than
    sequential planning needs."""
    scenario = n20(4, estimation="flood", planning="parallel")
    planner = scenario.planner.model_copy(update={"weights": WeightsConfig(robots=robot_weight)})
    scenario = scenario.model_copy(update={"planner": planner})
    result = run_team(scenario)
    greedy = GreedyPlanner(scenario.planner)
    for t in range(1, scenario.steps + 1):
        assert result.network[t]["belief_spread_robots"] == 0.0  # the premise: flood
        problem = planned_problem(result, t)
        chosen, colours = colour_parallel(greedy, problem)
        np.testing.assert_array_equal(result.u_des[t - 1], problem.candidates[chosen])
        if robot_weight == 0.0:
            expected, _ = greedy.rounds(problem, order=colour_order(colours))
            np.testing.assert_array_equal(chosen, expected)
        assert result.network[t]["colours"] == colours.max() + 1 < 20
    sequential = run_team(n20(4, estimation="flood", planning="sequential"))
    assert sum(r["plan_sub_rounds"] for r in result.network) < sum(
        r["plan_sub_rounds"] for r in sequential.network
    )


def test_parallel_without_a_sensing_range_plans_sequentially(tmp_path, capsys):
    from safetrack.cli import main

    result = run_team(load_scenario("paper-n4m5", steps=6))
    data = load_scenario("paper-n4m5", steps=6).model_dump(mode="json")
    data["team"]["planning"] = "parallel"
    path = tmp_path / "s.json"
    path.write_text(__import__("json").dumps(data))
    out = tmp_path / "out"
    assert main(["team", str(path), "--out", str(out), "--no-animation"]) == 0
    captured = capsys.readouterr()
    assert "parallel needs a finite model.sensing_range" in captured.err
    assert "sequential" in captured.out
    summary = __import__("json").loads((out / "summary.json").read_text())
    assert summary["team"]["planning"] == "sequential"
    parallel = run_team(Scenario.model_validate(data))
    np.testing.assert_array_equal(parallel.u, result.u)  # replicated = sequential greedy


# -- consensus ---------------------------------------------------------------------------
