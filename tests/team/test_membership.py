"""Membership beyond the first loss (reference 7.3): a second loss, a loss under consensus
with a horizon, a loss after the horizon has changed who a robot holds. Memory transport,
the real run_team; every survivor's own Report is read at every step."""

import numpy as np
import pytest

from safetrack.config import Scenario, load_scenario, position_count
from safetrack.team.launch import run_team
from safetrack.team.messages import Report
from safetrack.team.transport import MemoryTransport


class Reports(MemoryTransport):
    """The memory transport, keeping every robot's Report by step."""

    def __init__(self):
        super().__init__()
        self.reports: dict[int, dict[int, Report]] = {}

    def exchange(self, events):
        answers = super().exchange(events)
        for robot, answer in answers.items():
            if isinstance(answer, Report):
                self.reports.setdefault(answer.step, {})[robot] = answer
        return answers


def scenario(name, steps, failures, **team) -> Scenario:
    data = load_scenario(name, steps=steps).model_dump(mode="json")
    data["failures"] = failures
    data["team"] = {**data["team"], **team}
    return Scenario.model_validate(data)


def run(s: Scenario):
    transport = Reports()
    return run_team(s, transport=transport), transport.reports


def alive_at(s: Scenario, step: int) -> list[int]:
    dead = {f.robot for f in s.failures if f.step <= step}
    return [r for r in range(position_count(s.robots.initial)) if r not in dead]


def assert_sound(report: Report) -> None:
    """A belief sized to the bodies it lists, with symmetric positive definite
    covariances."""
    r, t = len(report.members), len(report.targets)
    assert report.robot_mean.shape == (r, 2) and report.robot_cov.shape == (2 * r, 2 * r)
    assert report.target_mean.shape[0] == t == report.target_cov.shape[0]
    for cov in (report.robot_cov, *report.target_cov):
        np.testing.assert_allclose(cov, cov.T, rtol=1e-12, atol=0)
        assert np.linalg.eigvalsh((cov + cov.T) / 2).min() > 0
    assert len(report.gps_used) == r == len(report.gps_rejected)


def assert_safe_on_the_truth(s: Scenario, result) -> None:
    for row in result.metrics[1:]:
        assert row["min_dist_true"] >= s.safety.d_min, row["step"]
        assert row["lambda2_true"] > 0, row["step"]


TWO_LOSSES = [{"robot": 1, "step": 2}, {"robot": 3, "step": 4}]


@pytest.mark.parametrize(
    "team",
    [{}, {"estimation": "consensus"}, {"estimation": "consensus", "horizon": 30.0}],
    ids=["flood", "consensus", "consensus-horizon"],
)
def test_after_a_second_loss_every_survivor_holds_exactly_the_survivors(team):
    s = scenario("paper-n5m5", 6, TWO_LOSSES, **team)
    result, reports = run(s)
    assert sorted(reports) == list(range(7))
    for step, by_robot in reports.items():
        alive = alive_at(s, step)
        assert sorted(by_robot) == alive, step
        for robot, report in by_robot.items():
            assert report.members == alive, (step, robot)  # (a horizon of 30 m holds all)
            assert_sound(report)
    assert [row["live_robots"] for row in result.network] == [5, 5, 4, 4, 3, 3, 3]
    assert [(f["robot"], f["step"], f["kind"]) for f in result.team["faults"]] == [
        (1, 2, "killed"),
        (3, 4, "killed"),
    ]
    assert result.team.ended is None and len(result.metrics) == 7
    alive = result.team["arrays"]["alive"]  # (T+1, N), trajectory.npz's
    assert not alive[4:, [1, 3]].any() and alive[4:, [0, 2, 4]].all() and alive[:2].all()
    assert_safe_on_the_truth(s, result)


def test_a_loss_after_the_horizon_changed_who_a_robot_holds():
    """team-n20m20-range with a 30 m horizon: robots hold only part of the team, and who
    they hold changes from step to step. Robot 0 dies at step 2 (held by some robots, not
    by others), robot 19 at step 4, after some robot's horizon took it in or let it go.
    No survivor holds a dead robot again, each holds itself and only live robots."""
    s = scenario(
        "team-n20m20-range",
        5,
        [{"robot": 0, "step": 2}, {"robot": 19, "step": 4}],
        horizon=30.0,
    )
    result, reports = run(s)
    held = {robot: set(report.members) for robot, report in reports[1].items()}
    assert any(0 in m for m in held.values()) and any(0 not in m for m in held.values())
    rehorizoned = [
        (step, robot)
        for step in (2, 3)
        for robot, report in reports[step].items()
        if 19 in set(report.members) ^ set(reports[step - 1][robot].members)
    ]
    assert rehorizoned, "no robot's horizon moved robot 19 before it died"
    for step, by_robot in reports.items():
        alive = alive_at(s, step)
        assert sorted(by_robot) == alive, step
        for robot, report in by_robot.items():
            assert robot in report.members and set(report.members) <= set(alive), (step, robot)
            assert report.members == sorted(report.members)
            assert_sound(report)
    assert [(f["robot"], f["step"]) for f in result.team["faults"]] == [(0, 2), (19, 4)]
    assert [row["live_robots"] for row in result.network] == [20, 20, 19, 19, 18, 18]
    assert_safe_on_the_truth(s, result)
