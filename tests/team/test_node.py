"""The robot node is sans-IO and holds no truth: its belief is a function of its briefing,
its own readings and what the radio brought."""

import ast
import subprocess
import sys
from pathlib import Path

import numpy as np

from safetrack.config import load_scenario
from safetrack.team import node as node_module
from safetrack.team.launch import run_team
from safetrack.team.messages import Briefing, Lost, Report, Round
from safetrack.team.node import RobotNode
from safetrack.team.transport import MemoryTransport


class Recording(MemoryTransport):
    """The memory transport, keeping every event robot ``robot`` was sent and its answers."""

    def __init__(self, robot):
        super().__init__()
        self.robot, self.events, self.answers = robot, [], []

    def start(self, briefings):
        self.briefing = briefings[self.robot]
        super().start(briefings)

    def exchange(self, events):
        answers = super().exchange(events)
        if self.robot in events:
            self.events.append(events[self.robot])
            self.answers.append(answers[self.robot])
        return answers


def test_node_imports_no_world_or_backend():
    tree = ast.parse(Path(node_module.__file__).read_text())
    imported = [node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)] + [
        alias.name
        for node in ast.walk(tree)
        if isinstance(node, ast.Import)
        for alias in node.names
    ]
    assert not [name for name in imported if name.startswith("safetrack.sim")]
    # Nor anything it imports: a fresh interpreter loads no simulator module with it.
    code = (
        "import sys, safetrack.team.node; "
        "print([m for m in sys.modules if m.startswith('safetrack.sim')])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_a_node_fed_its_events_reproduces_its_belief():
    # With loss the robots' beliefs differ, so a node's belief depends on what reached it.
    scenario = load_scenario("paper-n4m5", steps=6, loss=0.3)
    recording = Recording(robot=2)
    result = run_team(scenario, transport=recording)
    assert max(row["belief_spread_targets"] for row in result.network) > 0
    replay = RobotNode(recording.briefing)
    for event, answer in zip(recording.events, recording.answers, strict=True):
        (again,) = replay.handle(event)
        if isinstance(answer, Report):
            assert again.robot_mean.tobytes() == answer.robot_mean.tobytes()
            assert again.target_cov.tobytes() == answer.target_cov.tobytes()
        else:
            fields = {k: v for k, v in again.__dict__.items() if not k.endswith("_ms")}
            assert fields == {k: v for k, v in answer.__dict__.items() if not k.endswith("_ms")}


def test_lost_robot_is_marginalised_out():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((6, 6))
    cov = A @ A.T + 6 * np.eye(6)
    scenario = load_scenario("paper-n4m5").model_dump(mode="json")
    scenario["robots"]["initial"] = [[0.0, 0.0], [3.5, 0.0], [7.0, 0.0]]
    briefing = Briefing(
        robot=0,
        members=[0, 1, 2],
        scenario=scenario,
        robot_mean=[[0.0, 0.0], [3.5, 0.0], [7.0, 0.0]],
        robot_cov=cov.tolist(),
        target_mean=[[1.0, 1.0]],
        target_cov=[[[10.0, 0.0], [0.0, 10.0]]],
    )
    node = RobotNode(briefing)
    node.handle(Lost(1))
    assert node.members == [0, 1, 2]  # not under a decision in progress: from the next step
    node.handle(Round(1, "plan", 1, []))
    assert node.members == [0, 2]
    np.testing.assert_array_equal(node.belief.robot_mean, [[0.0, 0.0], [7.0, 0.0]])
    keep = [0, 1, 4, 5]
    np.testing.assert_array_equal(node.belief.robot_cov, cov[np.ix_(keep, keep)])
