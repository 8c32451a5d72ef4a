"""The robot node: one robot's estimator, planner and safety filter (reference 7.1).

Sans-IO, like h11: :meth:`RobotNode.handle` takes one event (a record of
:mod:`safetrack.team.messages`) and returns the messages it sends in answer. The node
never opens a socket, sleeps, reads a clock for its decisions or sees the truth: it knows
its briefing (scenario, the common prior, the team), its own readings and what the radio
brought. The same code runs in one process (memory transport, tests) or one process per
robot (Zenoh). Wall times it reports are measurements, never inputs to a decision.

The estimator, planner and safety filter are the centralized loop's, unchanged: the node
is the closed loop of reference 1 cut where information crosses between robots.
Beliefs are over the robots the node counts as members (state order = index order); a
robot lost to membership is marginalised out (its rows and columns dropped: the marginal
of a Gaussian).
"""

from __future__ import annotations

import time

import numpy as np

from safetrack.config import Scenario
from safetrack.estimation import filter_step, make_estimator, planning_model
from safetrack.estimation.belief import Belief
from safetrack.estimation.gps import GpsGate
from safetrack.models import SystemModel
from safetrack.models.measurements import Measurements
from safetrack.planning import PlanningProblem, get_planner
from safetrack.planning.candidates import closed_loop_inputs
from safetrack.safety.cbf import SafetyFilter
from safetrack.team.messages import (
    Ack,
    Action,
    Briefing,
    Broadcast,
    Choice,
    EndPhase,
    Lost,
    Packet,
    Report,
    Round,
    Sensed,
    Stop,
)


class RobotNode:
    """Robot ``briefing.robot`` of the team, with its own belief."""

    def __init__(self, briefing: Briefing):
        self.robot = briefing.robot
        self.scenario = Scenario.model_validate(briefing.scenario)
        self.members = list(briefing.members)
        self.belief = Belief(
            np.asarray(briefing.robot_mean, dtype=float),
            np.asarray(briefing.robot_cov, dtype=float),
            np.asarray(briefing.target_mean, dtype=float),
            np.asarray(briefing.target_cov, dtype=float),
        )
        # The randomised planners draw from the robot's own stream (team mode does not
        # reproduce `run` with them: there one stream serves world and planner alike).
        self.rng = np.random.default_rng([self.scenario.seed, 2, self.robot])
        self.u_applied = np.zeros(2)  # this robot's input of the current step
        # Its own filter's inputs for every member: the prediction of a robot whose
        # packet did not arrive uses this guess instead of the input it applied.
        self.u_team = np.zeros((len(self.members), 2))
        self.pending_lost: set[int] = set()
        self.step = 0
        self._new_step(0)
        self._configure()
        self.gate = GpsGate(self.scenario.gps, self.model.gps_var, len(self.members))
        # Per member: its fix reached this robot's last update (the next plan counts the
        # others as without GPS; see estimation.planning_model).
        self.gps_used = np.ones(len(self.members), dtype=bool)

    # -- the one entry point ------------------------------------------------------------
    def handle(self, event) -> list:
        """One event in, the messages to send out (for world events: one answer)."""
        if isinstance(event, Round):
            return [self._round(event)]
        if isinstance(event, EndPhase):
            self._absorb(event.step, event.inbox)
            if event.phase == "plan":
                return [self._act()]
            return [self._estimate()]
        if isinstance(event, Sensed):
            readings = event.readings
            own = Packet(**{**readings.__dict__, "u": self.u_applied.tolist()})
            self.packets[self.robot] = own
            self.unsent.append(own)
            return [Ack(self.robot, f"sensed {event.step}")]
        if isinstance(event, Lost):
            # Membership changes take effect at the next step: a death noticed mid-step
            # must not change the team under a decision in progress.
            self.pending_lost.add(event.robot)
            return [Ack(self.robot, f"lost {event.robot}")]
        if isinstance(event, Stop):
            return []
        raise TypeError(f"robot node: unexpected event {type(event).__name__}")

    def warm_up(self) -> None:
        """Plan and filter once on the prior and forget it: a fresh process then pays for
        loading compiled kernels and solvers before the clock starts, not in step 1. No
        state changes (a throwaway Generator: the node's own stream is untouched)."""
        plan = self.planner.plan(self._problem(), np.random.default_rng(0))
        self.safety.filter(self.belief.robot_mean, self.belief.robot_cov, plan.controls)

    # -- configuration for the current team ---------------------------------------------
    def _configure(self) -> None:
        s = self.scenario
        index = {g: i for i, g in enumerate(self.members)}
        # gps_denied names robots by scenario index; the model counts state positions.
        denied = [index[g] for g in s.model.gps_denied if g in index]
        self.model = SystemModel.from_config(
            s.model.model_copy(update={"gps_denied": denied}), s.dt
        )
        self.estimator = make_estimator(self.model)
        self.planner = get_planner(s.planner)
        self.safety = SafetyFilter(s.safety, s.robots.u_max)
        self.candidates = closed_loop_inputs(s.planner.candidates, s.robots.u_max)
        self.hops = s.team.max_hops or max(len(self.members) - 1, 1)
        self.position = index[self.robot]

    def _new_step(self, step: int) -> None:
        self.step = step
        self.packets: dict[int, Packet] = {}
        self.choices: dict[int, Choice] = {}
        self.unsent: list = []
        self.plan_ms = 0.0
        self.decided = False

    def _lose(self, robot: int) -> None:
        if robot not in self.members or robot == self.robot:
            return
        i = self.members.index(robot)
        keep = np.delete(np.arange(len(self.members)), i)
        rows = np.delete(np.arange(2 * len(self.members)), [2 * i, 2 * i + 1])
        b = self.belief
        joint = None
        if b.joint_cov is not None:  # robots come first in the joint state
            all_rows = np.concatenate(
                [rows, np.arange(2 * len(self.members), b.joint_cov.shape[0])]
            )
            joint = b.joint_cov[np.ix_(all_rows, all_rows)]
        self.belief = Belief(
            b.robot_mean[keep], b.robot_cov[np.ix_(rows, rows)], b.target_mean, b.target_cov, joint
        )
        self.u_team = self.u_team[keep]
        self.gate.remove(i)
        self.gps_used = np.delete(self.gps_used, i)
        self.members.remove(robot)
        self.packets.pop(robot, None)
        self.choices.pop(robot, None)
        self._configure()

    # -- sub-rounds -----------------------------------------------------------------------
    def _round(self, event: Round) -> Broadcast:
        if event.phase == "plan" and event.round == 1:
            for robot in sorted(self.pending_lost):
                self._lose(robot)
            self.pending_lost.clear()
            self._new_step(event.step)
            if self.scenario.team.planning == "replicated":
                self._plan_replicated()
        self._absorb(event.step, event.inbox)
        if event.phase == "plan" and not self.decided and self._my_turn(event.round):
            self._decide()
        records, self.unsent = self.unsent, []
        done = self.decided if event.phase == "plan" else True
        return Broadcast(self.robot, event.step, event.phase, event.round, records, done)

    def _absorb(self, step: int, inbox: list) -> None:
        """Keep what is new of this step, to relay it in the next sub-round (flooding)."""
        for record in inbox:
            if record.step != step or record.origin not in self.members:
                continue
            held = self.packets if isinstance(record, Packet) else self.choices
            if record.origin not in held:
                held[record.origin] = record
                self.unsent.append(record)

    # -- planning -------------------------------------------------------------------------
    def _problem(self) -> PlanningProblem:
        return PlanningProblem(
            self.belief,
            planning_model(self.model, self.gps_used),
            self.scenario.planner,
            self.candidates,
            self.scenario.seed,
        )

    def _plan_replicated(self) -> None:
        plan = self.planner.plan(self._problem(), self.rng)
        self.u_des = plan.controls
        self.plan_ms += plan.time_ms
        self.decided = True

    def _fixed(self) -> dict[int, int]:
        """The received choices, by state position."""
        return {self.members.index(o): c.candidate for o, c in self.choices.items()}

    def _my_turn(self, round_: int) -> bool:
        """Sequential greedy: decide once every earlier robot's choice is here, or at this
        robot's deadline (1 + its position x the hop bound: with a connected team and no
        loss the choices are here by then), computing the missing ones itself."""
        earlier = self.members[: self.position]
        return all(o in self.choices for o in earlier) or round_ >= 1 + self.position * self.hops

    def _decide(self) -> None:
        start = time.perf_counter()
        chosen, _ = self.planner.rounds(self._problem(), self._fixed(), last=self.position)
        k = int(chosen[self.position])
        choice = Choice(self.robot, self.step, k, self.candidates[k].tolist())
        self.choices[self.robot] = choice
        self.unsent.append(choice)
        self.decided = True
        self.plan_ms += 1e3 * (time.perf_counter() - start)

    def _act(self) -> Action:
        if self.scenario.team.planning == "sequential":
            start = time.perf_counter()  # every robot's input: received, else its own round
            chosen, _ = self.planner.rounds(self._problem(), self._fixed())
            self.u_des = self.candidates[chosen]
            self.plan_ms += 1e3 * (time.perf_counter() - start)
        safe = self.safety.filter(self.belief.robot_mean, self.belief.robot_cov, self.u_des)
        self.u_team = safe.u
        self.u_applied = safe.u[self.position].copy()
        return Action(
            origin=self.robot,
            step=self.step,
            u=self.u_applied.tolist(),
            u_des=self.u_des[self.position].tolist(),
            plan_ms=self.plan_ms,
            safety_ms=safe.time_ms,
            qp_status=safe.status.value,
            qp_mode=safe.mode.value,
            qp_scale=safe.scale,
            qp_slack=safe.slack_max,
            qp_active=";".join(safe.active),
        )

    # -- estimation -----------------------------------------------------------------------
    def _estimate(self) -> Report:
        start = time.perf_counter()
        u = self.u_team.copy()
        for o, packet in self.packets.items():
            u[self.members.index(o)] = packet.u
        z = self._measurements()
        # Step 0 is the measurement before the first move (reference 1): no prediction.
        self.belief, screened = filter_step(
            self.estimator, self.gate, self.belief, z, u if self.step > 0 else None
        )
        self.gps_used = screened.used
        b = self.belief
        return Report(
            origin=self.robot,
            step=self.step,
            members=list(self.members),
            robot_mean=b.robot_mean.tolist(),
            robot_cov=b.robot_cov.tolist(),
            target_mean=b.target_mean.tolist(),
            target_cov=b.target_cov.tolist(),
            estimate_ms=1e3 * (time.perf_counter() - start),
            packets=len(self.packets),
            gps_used=screened.used.tolist(),
            gps_rejected=int(screened.rejected.sum()),
        )

    def _measurements(self) -> Measurements:
        """The packets held, as the centralized loop's arrays: row i = member i's
        readings; a robot whose packet is missing contributes no measurement."""
        n, m = len(self.members), self.belief.n_targets
        index = {g: i for i, g in enumerate(self.members)}
        m_r, m_t = len(self.model.robot_sensor.angular), len(self.model.target_sensor.angular)
        gps, gps_valid = np.zeros((n, 2)), np.zeros(n, dtype=bool)
        robots, robots_valid = np.zeros((n, n, m_r)), np.zeros((n, n), dtype=bool)
        targets, targets_valid = np.zeros((n, m, m_t)), np.zeros((n, m), dtype=bool)
        for origin in sorted(self.packets):  # canonical order, never arrival order
            packet, i = self.packets[origin], index[origin]
            if packet.gps is not None:
                gps[i], gps_valid[i] = packet.gps, True
            for j, reading in zip(packet.robot_ids, packet.robot_z, strict=True):
                if j in index:
                    robots[i, index[j]], robots_valid[i, index[j]] = reading, True
            if packet.target_ids:
                targets[i, packet.target_ids] = packet.target_z
                targets_valid[i, packet.target_ids] = True
        return Measurements(gps, gps_valid, robots, robots_valid, targets, targets_valid)
