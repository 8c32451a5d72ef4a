"""``team.planning`` (reference 7.2, 7.4): how a robot node comes to its desired inputs.

- ``replicated``: every robot plans for the team on its own belief and keeps its row;
- ``sequential``: the distributed greedy, robot i deciding after robots 0..i-1 (their
  choices relayed);
- ``parallel``: robots that cannot interact decide at once, colour by colour.

A planning mode is a small object the node holds, with the same calls: at the step's first
planning sub-round (:meth:`Planning.start`), in every sub-round (:meth:`Planning.sub_round`)
and at the end of planning (:meth:`Planning.inputs`: the desired inputs the safety filter
then filters). It owns the choices and colours the radio brought in the step; the node
relays them.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

import numpy as np

from safetrack.planning.greedy import GreedyPlanner, interaction_colours, interaction_distance
from safetrack.team.messages import Choice, Turn

if TYPE_CHECKING:
    from safetrack.team.node import RobotNode


def make_planning(node: RobotNode) -> Planning:
    """The planning mode ``team.planning`` names. Parallel needs a finite sensing range;
    without one every robot interacts and colour-parallel planning is the sequential one
    (reference 7.4)."""
    mode = node.scenario.team.planning
    if mode == "replicated":
        return ReplicatedPlanning(node)
    interaction = interaction_distance(node.scenario.model.sensing_range, node.candidates)
    if mode == "parallel" and interaction is not None:
        return ParallelPlanning(node, interaction)
    return SequentialPlanning(node)


class Planning:
    """What every planning mode holds in a step: the choices and colours heard, whether
    this robot has decided, and the time its planning took."""

    name = ""

    def __init__(self, node: RobotNode):
        self.node = node
        self.choices: dict[int, Choice] = {}
        self.turns: dict[int, int] = {}  # parallel: robot -> the colour it announced
        self.decided = False
        self.plan_ms = 0.0

    def new_step(self) -> None:
        self.choices, self.turns = {}, {}
        self.decided, self.plan_ms = False, 0.0

    def start(self) -> None:
        """At the step's first planning sub-round, before its inbox."""

    def sub_round(self, round_: int) -> None:
        """A planning sub-round, its inbox kept: decide if it is this robot's turn."""
        if not self.decided and self._my_turn(round_):
            self._decide()

    def inputs(self) -> np.ndarray:
        """The desired inputs (N, 2) at the end of planning, by state position."""
        raise NotImplementedError

    def relays(self, record: Choice | Turn) -> bool:
        """Flooding relays every new record."""
        return True

    def colours(self) -> int:
        """The colours its plan used (parallel; 0 otherwise)."""
        return 0

    def _my_turn(self, round_: int) -> bool:
        return False

    def _decide(self) -> None:
        raise NotImplementedError


class ReplicatedPlanning(Planning):
    """Every robot plans for the team on its own belief, with its own random stream."""

    name = "replicated"

    def __init__(self, node: RobotNode):
        super().__init__(node)
        self.u_des = np.zeros((len(node.members), 2))

    def start(self) -> None:
        plan = self.node.planner.plan(self.node.problem(), self.node.rng)
        self.u_des = plan.controls
        self.plan_ms += plan.time_ms
        self.decided = True

    def inputs(self) -> np.ndarray:
        return self.u_des


class _Greedy(Planning):
    """The distributed greedy (Algorithm 1 cut between robots): decide once the choices of
    every robot that decides before this one are here, or at this robot's deadline
    (1 + its turn x the hop bound: with a connected team and no loss the choices are
    here by then), computing the missing ones itself."""

    def __init__(self, node: RobotNode):
        super().__init__(node)
        if not isinstance(node.planner, GreedyPlanner):  # (the scenario's check says so)
            raise TypeError(f"team.planning: {self.name} needs the greedy planner")
        self.planner = node.planner

    def _fixed(self) -> dict[int, int]:
        """The received choices, by state position."""
        members = self.node.members
        return {members.index(o): c.candidate for o, c in self.choices.items()}

    def _hops(self) -> int:
        """The sub-rounds a choice takes to reach every robot."""
        return self.node.scenario.team.max_hops or max(len(self.node.members) - 1, 1)

    def _decide(self) -> None:
        node = self.node
        start = time.perf_counter()
        k = int(self._chosen()[node.position])
        choice = Choice(node.robot, node.step, k, node.candidates[k].tolist())
        self.choices[node.robot] = choice
        node.unsent.append(choice)
        self.decided = True
        self.plan_ms += 1e3 * (time.perf_counter() - start)

    def _chosen(self) -> np.ndarray:
        """Every robot's candidate (by state position) as this robot decides."""
        raise NotImplementedError


class SequentialPlanning(_Greedy):
    """Robot i decides after robots 0..i-1, whose choices the radio brings."""

    name = "sequential"

    def _my_turn(self, round_: int) -> bool:
        node = self.node
        ready = all(o in self.choices for o in node.members[: node.position])
        return ready or round_ >= 1 + node.position * self._hops()

    def _chosen(self) -> np.ndarray:
        chosen, _ = self.planner.rounds(self.node.problem(), self._fixed(), last=self.node.position)
        return chosen

    def inputs(self) -> np.ndarray:
        """Every robot's input: received, else its own round."""
        start = time.perf_counter()
        chosen, _ = self.planner.rounds(self.node.problem(), self._fixed())
        self.plan_ms += 1e3 * (time.perf_counter() - start)
        return self.node.candidates[chosen]


class ParallelPlanning(_Greedy):
    """Colour the interaction graph on this robot's estimates (greedy, in member order)
    and announce its own colour (a Turn, relayed as far as choices).

    A robot waits for the interacting robots whose (announced colour, index) is smaller
    than its own: with equal beliefs those of lower colours, in colour order (exactly the
    centralized schedule of :func:`colour_turns`). When beliefs differ (consensus) two
    robots may colour differently, but the announced pairs order every robot the same
    way, so no two robots ever wait for each other."""

    name = "parallel"

    def __init__(self, node: RobotNode, interaction: float):
        super().__init__(node)
        self.interaction = interaction  # D: farther apart, two robots share no target
        self.view_colours = np.zeros(0, dtype=int)  # every member's, on its estimates
        self.near: list[int] = []  # the robots (state positions) it interacts with
        self.colour = 0
        self.colours_used = 0
        self._earlier_cache: tuple[int, tuple[list[int], bool]] | None = None

    def start(self) -> None:
        node = self.node
        mean = node.belief.robot_mean
        colours = interaction_colours(mean, self.interaction)
        gap = mean - mean[node.position]
        near = np.einsum("nk,nk->n", gap, gap) <= self.interaction**2
        near[node.position] = False
        self.view_colours = colours
        self.near = np.flatnonzero(near).tolist()
        self.colour = int(colours[node.position])
        self.colours_used = int(colours.max()) + 1
        self.turns[node.robot] = self.colour
        node.unsent.append(Turn(node.robot, node.step, self.colour))
        self._earlier_cache = None

    def relays(self, record: Choice | Turn) -> bool:
        """A choice (or colour) goes only as far as the robots it can interact with
        (within the interaction distance of its origin, on this robot's estimates)."""
        node = self.node
        mean = node.belief.robot_mean
        gap = mean[node.members.index(record.origin)] - mean[node.position]
        return float(gap @ gap) <= self.interaction**2

    def colours(self) -> int:
        return self.colours_used

    def _hops(self) -> int:
        """A choice must reach the robots within the interaction distance D; on a
        connected team a hop covers about half the radio range or more."""
        team = self.node.scenario.team
        return team.max_hops or math.ceil(
            2 * self.interaction / self.node.scenario.safety.comm_range
        )

    def _earlier(self) -> tuple[list[int], bool]:
        """The robots (state positions) this one waits for, in the order they decide, and
        whether every interacting robot's colour has been announced (computed again only
        when a new Turn has arrived: within a step Turns are only added)."""
        if self._earlier_cache is not None and self._earlier_cache[0] == len(self.turns):
            return self._earlier_cache[1]
        members = self.node.members

        def key(k: int) -> tuple[int, int]:
            return self.turns.get(members[k], int(self.view_colours[k])), members[k]

        mine = (self.colour, self.node.robot)
        earlier = sorted((k for k in self.near if key(k) < mine), key=key)
        answer = earlier, all(members[k] in self.turns for k in self.near)
        self._earlier_cache = (len(self.turns), answer)
        return answer

    def _my_turn(self, round_: int) -> bool:
        earlier, announced = self._earlier()
        ready = announced and all(self.node.members[k] in self.choices for k in earlier)
        return ready or round_ >= 1 + self.colour * self._hops()

    def _chosen(self) -> np.ndarray:
        """Algorithm 1 over the robots before it (their choices applied), then it."""
        earlier, _ = self._earlier()
        fixed = {k: c for k, c in self._fixed().items() if k in earlier}
        order = [*earlier, self.node.position]
        chosen, _ = self.planner.rounds(self.node.problem(), fixed, order=order)
        return chosen

    def inputs(self) -> np.ndarray:
        """The received choices; the others stay put."""
        u_des = np.zeros((len(self.node.members), 2))
        for k, c in self._fixed().items():
            u_des[k] = self.node.candidates[c]
        return u_des
