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

import dataclasses
import math
import time
from collections import Counter

import numpy as np

from safetrack.config import Scenario
from safetrack.estimation import filter_step, make_estimator, planning_model
from safetrack.estimation.belief import Belief
from safetrack.estimation.ekf import likely_readers, predicted_robot_cov
from safetrack.estimation.gps import GpsGate
from safetrack.models import SystemModel
from safetrack.models.measurements import Measurements
from safetrack.planning import PlanningProblem, get_planner
from safetrack.planning.candidates import closed_loop_inputs
from safetrack.planning.greedy import interaction_colours, interaction_distance
from safetrack.safety.cbf import SafetyFilter
from safetrack.team import consensus
from safetrack.team.checks import Team, check_between_robots, check_packet
from safetrack.team.messages import (
    Ack,
    Action,
    Briefing,
    Broadcast,
    Choice,
    Consensus,
    EndPhase,
    Lost,
    Packet,
    Report,
    Round,
    Sensed,
    Stop,
    Turn,
)
from safetrack.team.protocol import Protocol, RecordError


@dataclasses.dataclass(frozen=True)
class _Past:
    """A past step under ``team.consensus_lag``: its final state (the prior pairs it
    used, its novel pairs as last combined), its own readings' state, and what
    predicted it from the step before (None for step 0)."""

    step: int
    final: consensus.InformationState
    raw: consensus.InformationState
    into: tuple[np.ndarray, np.ndarray] | None


def _predict(estimator, belief: Belief, into) -> Belief:
    """``belief`` predicted with ``into`` = (the robots' inputs, covariance added to the
    predicted robot block)."""
    u, added = into
    p = estimator.predict(belief, u)
    return Belief(p.robot_mean, p.robot_cov + added, p.target_mean, p.target_cov)


class RobotNode:
    """Robot ``briefing.robot`` of the team, with its own belief."""

    def __init__(self, briefing: Briefing):
        self.robot = briefing.robot
        self.scenario = Scenario.model_validate(briefing.scenario)
        self.members = list(briefing.members)
        self.targets = list(range(len(briefing.target_mean)))  # the targets it holds
        self.gone: set[int] = set()  # robots lost to membership (never held again)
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
        # Consensus estimation: this step's information state, the robots heard in the
        # last round (the Metropolis weights' degree) and the GPS screen of its update.
        self.state: consensus.InformationState | None = None
        self.raw: consensus.InformationState | None = None  # the pass's own readings alone
        self.degree = 0
        self.screened = None
        self.first_pass: tuple[Belief, list[Consensus]] | None = None  # the target pass's
        # team.consensus_lag: the last steps' states, oldest first (see _refilter), and
        # what predicted this step's prior (inputs, covariance added)
        self.history: list[_Past] = []
        self.into: tuple[np.ndarray, np.ndarray] | None = None
        self.step_refilter = False
        self.step = 0
        self._new_step(0)
        self._configure()
        self.gate = GpsGate(self.scenario.gps, self.model.gps_var, len(self.members))
        self.protocol = Protocol(consensus=self.scenario.team.estimation == "consensus")
        self.sizes = Team(
            robots=len(briefing.members),
            targets=len(self.targets),
            target_dim=self.belief.target_mean.shape[1],
            candidates=len(self.candidates),
            robot_z=len(self.model.robot_sensor.angular),
            target_z=len(self.model.target_sensor.angular),
            consensus_lag=self.scenario.team.consensus_lag,
            u_max=self.scenario.robots.u_max,
        )
        # What it dropped since its last Report, by reason (messages.REJECTIONS).
        self.rejected: Counter[str] = Counter()
        # Per member: its fix reached this robot's last update (the next plan counts the
        # others as without GPS; see estimation.planning_model).
        self.gps_used = np.ones(len(self.members), dtype=bool)

    # -- the one entry point ------------------------------------------------------------
    def handle(self, event) -> list:
        """One event in, the messages to send out (for world events: one answer).

        An event out of order (:mod:`safetrack.team.protocol`) or whose readings do not
        fit the team raises :class:`~safetrack.team.protocol.ProtocolError` and changes
        nothing; a record of an inbox that does not fit is dropped and counted."""
        if isinstance(event, Sensed):
            readings = event.readings
            if readings.origin != self.robot or readings.step != event.step:
                raise RecordError("Sensed: the readings are not this robot's of this step")
            check_packet(readings, self.sizes)
        self.protocol.advance(event)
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
            if self.scenario.team.estimation == "consensus":  # only its input goes out
                self.unsent.append(
                    Packet(readings.origin, readings.step, None, [], [], [], [], own.u)
                )
            else:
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

    def reject(self, reason: str) -> None:
        """Count something its process dropped before it reached :meth:`handle`."""
        self.rejected[reason] += 1

    def warm_up(self) -> None:
        """Plan and filter once on the prior and forget it: a fresh process then pays for
        loading compiled kernels and solvers before the clock starts, not in step 1. No
        state changes (a throwaway Generator: the node's own stream is untouched)."""
        plan = self.planner.plan(self._problem(), np.random.default_rng(0))
        self.safety.filter(self.belief.robot_mean, self.belief.robot_cov, plan.controls)
        if self.scenario.team.estimation == "consensus":
            consensus.warm_up()

    # -- configuration ------------------------------------------------------------------
    def _configure(self) -> None:
        """What the scenario alone sets (once), then what the current team sets."""
        s = self.scenario
        self.planner = get_planner(s.planner)
        # Under consensus the robots' beliefs differ: each keeps its share of a pair's
        # collision row (flood: every robot solves the same QP, the joint rows hold).
        self.safety = SafetyFilter(
            s.safety, s.robots.u_max, shared=s.team.estimation == "consensus"
        )
        self.candidates = closed_loop_inputs(s.planner.candidates, s.robots.u_max)
        # parallel needs a finite sensing range; without one every robot interacts and
        # colour-parallel planning is the sequential one (reference 7.4).
        self.interaction = interaction_distance(s.model.sensing_range, self.candidates)
        self.planning = s.team.planning
        if self.planning == "parallel" and self.interaction is None:
            self.planning = "sequential"
        self.model = None
        self._configure_team()

    def _configure_team(self) -> None:
        """The model (its GPS-denied robots by state position), the robot's own position
        and the hop bound, for the robots held now (after a loss or a horizon change:
        only what the members set, since a rehorizon changes them most steps)."""
        s = self.scenario
        index = {g: i for i, g in enumerate(self.members)}
        # gps_denied names robots by scenario index; the model counts state positions.
        denied = [index[g] for g in s.model.gps_denied if g in index]
        if self.model is None or self.model.gps_denied != frozenset(denied):
            self.model = SystemModel.from_config(
                s.model.model_copy(update={"gps_denied": denied}), s.dt
            )
            self.estimator = make_estimator(self.model)
        self.hops = s.team.max_hops or max(len(self.members) - 1, 1)
        self.position = index[self.robot]
        if self.planning == "parallel" and s.team.max_hops is None:
            # A choice must reach the robots within the interaction distance D; on a
            # connected team a hop covers about half the radio range or more.
            self.hops = math.ceil(2 * self.interaction / s.safety.comm_range)

    def _new_step(self, step: int) -> None:
        self.step = step
        self.packets: dict[int, Packet] = {}
        self.choices: dict[int, Choice] = {}
        self.turns: dict[int, int] = {}  # parallel: robot -> the colour it announced
        self.unsent: list = []
        self.heard: list[Consensus] = []
        self.plan_ms = 0.0
        self.estimate_ms = 0.0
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
        self.gone.add(robot)
        self.history = []  # (states over the old team)
        self.packets.pop(robot, None)
        self.choices.pop(robot, None)
        self._configure_team()

    # -- sub-rounds -----------------------------------------------------------------------
    def _round(self, event: Round) -> Broadcast:
        if event.phase == "plan" and event.round == 1:
            for robot in sorted(self.pending_lost):
                self._lose(robot)
            self.pending_lost.clear()
            self._new_step(event.step)
            if self.planning == "replicated":
                self._plan_replicated()
            elif self.planning == "parallel":
                self._colour()
        self._absorb(event.step, event.inbox)
        if event.phase == "plan" and not self.decided and self._my_turn(event.round):
            self._decide()
        if event.phase == "consensus":
            self._consensus_round(event.round)
        records, self.unsent = self.unsent, []
        done = self.decided if event.phase == "plan" else True
        return Broadcast(self.robot, event.step, event.phase, event.round, records, done)

    def _absorb(self, step: int, inbox: list) -> None:
        """Keep what is new of this step, to relay it in the next sub-round (flooding)."""
        for record in inbox:
            if record.step != step or record.origin not in self.members:
                continue
            try:
                check_between_robots(record, self.sizes)
            except RecordError:
                self.rejected["bad record"] += 1
                continue
            if isinstance(record, Consensus):  # averaged, never relayed
                self.heard.append(record)
                continue
            held = {Packet: self.packets, Choice: self.choices, Turn: self.turns}[type(record)]
            if record.origin not in held:
                held[record.origin] = record.colour if isinstance(record, Turn) else record
                if self._relays(record):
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

    def _relays(self, record) -> bool:
        """Flooding relays every new record, except that under parallel planning a choice
        goes only as far as the robots it can interact with (within the interaction
        distance of its origin, on this robot's estimates)."""
        if isinstance(record, Packet):  # (under consensus: its input only)
            return True
        if self.planning == "parallel":
            mean = self.belief.robot_mean
            gap = mean[self.members.index(record.origin)] - mean[self.position]
            return float(gap @ gap) <= self.interaction**2
        return True

    def _fixed(self) -> dict[int, int]:
        """The received choices, by state position."""
        return {self.members.index(o): c.candidate for o, c in self.choices.items()}

    def _colour(self) -> None:
        """Parallel: colour the interaction graph on this robot's estimates (greedy, in
        member order) and announce its own colour (a Turn, relayed as far as choices).

        A robot waits for the interacting robots whose (announced colour, index) is
        smaller than its own: with equal beliefs those of lower colours, in colour order
        (exactly the centralized schedule of :func:`colour_turns`). When beliefs differ
        (consensus) two robots may colour differently, but the announced pairs order every
        robot the same way, so no two robots ever wait for each other."""
        colours = interaction_colours(self.belief.robot_mean, self.interaction)
        gap = self.belief.robot_mean - self.belief.robot_mean[self.position]
        near = np.einsum("nk,nk->n", gap, gap) <= self.interaction**2
        near[self.position] = False
        self.view_colours = colours
        self.near = np.flatnonzero(near).tolist()
        self.colour = int(colours[self.position])
        self.colours_used = int(colours.max()) + 1
        self.turns[self.robot] = self.colour
        self.unsent.append(Turn(self.robot, self.step, self.colour))
        self._earlier_cache: tuple[int, tuple[list[int], bool]] | None = None

    def _earlier(self) -> tuple[list[int], bool]:
        """Parallel: the robots (state positions) this one waits for, in the order they
        decide, and whether every interacting robot's colour has been announced (computed
        again only when a new Turn has arrived: within a step Turns are only added)."""
        if self._earlier_cache is not None and self._earlier_cache[0] == len(self.turns):
            return self._earlier_cache[1]
        key = lambda k: (  # noqa: E731
            self.turns.get(self.members[k], int(self.view_colours[k])),
            self.members[k],
        )
        mine = (self.colour, self.robot)
        earlier = sorted((k for k in self.near if key(k) < mine), key=key)
        answer = earlier, all(self.members[k] in self.turns for k in self.near)
        self._earlier_cache = (len(self.turns), answer)
        return answer

    def _my_turn(self, round_: int) -> bool:
        """Distributed greedy: decide once the choices of every robot that decides before
        this one (sequential: robots 0..i-1; parallel: see :meth:`_colour`) are here, or at
        this robot's deadline (1 + its position, or colour, x the hop bound: with a
        connected team and no loss the choices are here by then), computing the missing
        ones itself."""
        if self.planning == "parallel":
            earlier, announced = self._earlier()
            earlier, turn = [self.members[k] for k in earlier], self.colour
        else:
            earlier, turn, announced = self.members[: self.position], self.position, True
        ready = announced and all(o in self.choices for o in earlier)
        return ready or round_ >= 1 + turn * self.hops

    def _decide(self) -> None:
        start = time.perf_counter()
        if self.planning == "parallel":  # Algorithm 1 over the robots before it, then it
            earlier, _ = self._earlier()
            fixed = {k: c for k, c in self._fixed().items() if k in earlier}
            order = [*earlier, self.position]
            chosen, _ = self.planner.rounds(self._problem(), fixed, order=order)
        else:
            chosen, _ = self.planner.rounds(self._problem(), self._fixed(), last=self.position)
        k = int(chosen[self.position])
        choice = Choice(self.robot, self.step, k, self.candidates[k].tolist())
        self.choices[self.robot] = choice
        self.unsent.append(choice)
        self.decided = True
        self.plan_ms += 1e3 * (time.perf_counter() - start)

    def _act(self) -> Action:
        if self.planning == "sequential":
            start = time.perf_counter()  # every robot's input: received, else its own round
            chosen, _ = self.planner.rounds(self._problem(), self._fixed())
            self.u_des = self.candidates[chosen]
            self.plan_ms += 1e3 * (time.perf_counter() - start)
        elif self.planning == "parallel":  # the received choices; the others stay put
            self.u_des = np.zeros((len(self.members), 2))
            for k, c in self._fixed().items():
                self.u_des[k] = self.candidates[c]
        local = self._neighbourhood()
        rows = np.stack([2 * local, 2 * local + 1], axis=1).ravel()
        b = self.belief
        own = int(np.flatnonzero(local == self.position)[0])
        cov = predicted_robot_cov(b.robot_cov[np.ix_(rows, rows)], self.model)  # (see loop)
        safe = self.safety.filter(b.robot_mean[local], cov, self.u_des[local], own=own)
        self.u_team = self.u_des.copy()  # its guess of what the others apply
        self.u_team[local] = safe.u
        self.u_applied = safe.u[own].copy()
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
            colours=self.colours_used if self.planning == "parallel" else 0,
        )

    def _neighbourhood(self) -> np.ndarray:
        """The robots (state positions) whose safety this robot's filter covers. Flood:
        the whole team (every belief is the centralized one). Consensus: a belief is good
        only near its robot, so the robots near it that its
        estimated radio graph (within that disc, ``team.safety_radius``) connects to it;
        the filter keeps that graph connected and its robots apart."""
        n = len(self.members)
        if self.scenario.team.estimation != "consensus":
            return np.arange(n)
        comm = self.scenario.safety.comm_range
        horizon = self.scenario.team.safety_radius or 2 * comm
        mean = self.belief.robot_mean
        gap = mean[:, None] - mean[None]
        distance2 = np.einsum("ijk,ijk->ij", gap, gap)
        inside = distance2[self.position] <= horizon**2
        linked = (distance2 <= comm**2) & inside[:, None] & inside[None]
        reached = np.zeros(n, dtype=bool)
        reached[self.position] = True
        frontier = reached.copy()
        while frontier.any():  # breadth-first over the estimated radio graph
            frontier = linked[frontier].any(axis=0) & ~reached
            reached |= frontier
        return np.flatnonzero(reached)

    # -- estimation -----------------------------------------------------------------------
    def _local_update(self) -> None:
        """Consensus: the update with this robot's own readings, kept as the rounds'
        starting state. The prediction uses the inputs the robots applied (flooded before
        the rounds); a robot whose input did not arrive is predicted by this robot's own
        safety filter's input for it, with the error of that guess as extra process
        noise: variance u_max^2 / 4 per axis (an input uniform over |u| <= u_max)."""
        start = time.perf_counter()
        z = self._measurements()
        predicted, self.into = self.belief, None
        if self.step > 0:  # step 0 is the measurement before the first move
            self.into = self._inputs()
            predicted = _predict(self.estimator, self.belief, self.into)
        screened, z, self.screened = self.gate.screen(predicted, z)
        if self.into is not None:  # (what a reset added, for predicting this step again)
            self.into = self.into[0], self.into[1] + screened.robot_cov - predicted.robot_cov
        predicted = screened
        readers = None
        if self.model.config.observer_correlation == "bounded":
            # Its z holds its own readings only: who else reads a target, it estimates.
            readers = likely_readers(predicted, self.model.sensing_range)
        posterior = self.estimator.update(predicted, z, readers)
        own = self.packets[self.robot]
        informed = [self.position] + [
            self.members.index(j) for j in own.robot_ids if j in self.members
        ]
        seen = np.flatnonzero(z.targets_valid[self.position])
        fix = None
        if z.gps_valid[self.position]:  # the fix its update used: (I, z) / sigma^2
            var = self.model.gps_var
            fix = np.eye(2) / var, z.gps[self.position] / var
        self.state = consensus.local_state(
            self.robot,
            predicted,
            posterior,
            self.members,
            self.targets,
            informed,
            [self.targets[k] for k in seen],
            fix,
        )
        self._start_pass()
        self.step_refilter = bool(self.history)
        self.estimate_ms = 1e3 * (time.perf_counter() - start)

    def _inputs(self) -> tuple[np.ndarray, np.ndarray]:
        """What predicts this step's prior (see :meth:`_local_update`): the inputs, and
        the covariance added to the predicted robot block."""
        u = self.u_team.copy()
        for o, packet in self.packets.items():
            u[self.members.index(o)] = packet.u
        unknown = np.ones(len(self.members), dtype=bool)
        unknown[[self.members.index(o) for o in self.packets]] = False
        return u, np.diag(np.repeat(unknown, 2) * self.scenario.robots.u_max**2 / 4)

    def _start_pass(self) -> None:
        """The state a pass of rounds starts from is the robot's own readings alone: kept
        (``team.consensus_novel: packed`` subtracts it from the neighbours' states), with
        its readings' weight 1 on every target."""
        if self.scenario.team.novel == "packed":
            ones = np.ones(len(self.state.targets))
            self.state = dataclasses.replace(self.state, target_weights={self.robot: ones})
        self.raw = self.state

    def _consensus_round(self, round_: int) -> None:
        """Round 1 starts from the local update, later rounds from the average of what
        the neighbours sent in the last; each then sends this robot's state."""
        if round_ == 1:
            self._local_update()
        start = time.perf_counter()
        if round_ > 1:
            self._average()
        team = self.scenario.team
        if team.consensus_target_pass and round_ == team.consensus_rounds + 1:
            self.first_pass = consensus.fused_belief(self.state), self.last_heard
            self.state = consensus.target_pass(
                self.robot, self.state, self.first_pass[0], self._measurements(), self.model
            )
            self._start_pass()
        state = self.state
        if round_ == 1 and self.history:  # team.consensus_lag: the past steps' states
            # (prior pairs only the oldest's, which the neighbours intersect: see
            # _refilter; this step's they do not use)
            for k, past in enumerate(self.history):
                past_state = past.final if k == 0 else consensus.without_priors(past.final)
                self.unsent.append(self._record(round_, past_state, self.step - past.step))
            state = consensus.without_priors(state)
        self.unsent.append(self._record(round_, state))
        self.estimate_ms += 1e3 * (time.perf_counter() - start)

    def _record(self, round_: int, s: consensus.InformationState, lag: int = 0) -> Consensus:
        return Consensus(
            origin=self.robot,
            step=self.step,
            round=round_,
            lag=lag,
            degree=self.degree,
            members=list(s.robots),  # (none in the target pass)
            targets=list(s.targets),
            **{name: getattr(s, name) for name in consensus.InformationState.ARRAYS},
            weight_robots=sorted(s.weights),
            weights=[s.weights[r] for r in sorted(s.weights)],
            observed=[list(s.observed.get(r, ())) for r in sorted(s.weights)],
            target_weights=np.array(
                [s.target_weights[r] for r in sorted(s.weights)]
                if s.target_weights is not None
                else np.zeros((0, len(s.targets)))
            ).reshape(-1, len(s.targets)),
        )

    @staticmethod
    def _state(r: Consensus) -> consensus.InformationState:
        return consensus.InformationState(
            **{name: getattr(r, name) for name in consensus.InformationState.ARRAYS},
            weights=dict(zip(r.weight_robots, r.weights, strict=True)),
            robots=tuple(r.members),
            targets=tuple(r.targets),
            observed={o: tuple(ids) for o, ids in zip(r.weight_robots, r.observed, strict=True)},
            target_weights=dict(zip(r.weight_robots, r.target_weights, strict=True))
            if len(r.target_weights)
            else None,
        )

    def _average(self) -> None:
        heard = sorted(self.heard, key=lambda r: r.origin)  # canonical order
        lagged: dict[int, list] = {}
        for r in heard:
            if r.lag:
                lagged.setdefault(r.lag, []).append((self._state(r), r.degree))
        self.heard = [r for r in heard if not r.lag]
        # (the past steps are filtered again once, after round 1, which brought them)
        deferred = self.step_refilter and self._refilter(lagged)
        self.step_refilter = False
        received = [(self._state(r), r.degree) for r in self.heard]
        self.degree = len(received)
        if any(
            s.robots != self.state.robots or s.targets != self.state.targets for s, _ in received
        ):
            # (a robot lost mid-pass) a pair marginalised to the bodies both hold is no
            # longer a sum of the robots' own pairs: no subtracting for the rest of it
            self.raw = None
        priors = self.scenario.team.consensus_priors
        raw = self.raw if self.scenario.team.novel == "packed" else None
        self.state = consensus.average(
            self.state, received, self.degree, priors, raw, average_priors=not deferred
        )
        self.last_heard, self.heard = self.heard, []

    def _refilter(self, lagged: dict[int, list]) -> bool:
        """``team.consensus_lag`` K: the last K steps filtered again, and this step's prior
        predicted from them. The oldest step's prior pairs are averaged with those its
        neighbours sent (covariance intersection, as in a round), then every one of the K
        steps adds its novel pairs packed with the neighbours' of that step
        (:func:`consensus.repack`: one more hop of readings each time a step is filtered
        again, none counted twice) and is predicted to the next. So a step's readings
        travel L + K hops in all, and only priors K steps old are intersected. The
        refiltered steps are kept for the next step's. False (and the history
        forgotten) where a step's bodies differ from this one's (a robot lost).
        """
        history, self.history = self.history, []
        if any(
            p.final.robots != self.state.robots or p.final.targets != self.state.targets
            for p in history
        ):
            return False
        priors = self.scenario.team.consensus_priors
        refiltered, chain = [], None
        for k, past in enumerate(history):
            final = past.final
            if chain is not None:  # the prior predicted from the step before, filtered again
                final = dataclasses.replace(final, **consensus.prior_pairs(chain))
            state = consensus.repack(
                final, past.raw, lagged.get(self.step - past.step, []), priors if k == 0 else None
            )
            if state is None:
                return False
            refiltered.append(dataclasses.replace(past, final=state))
            into = history[k + 1].into if k + 1 < len(history) else self.into
            chain = _predict(self.estimator, consensus.fused_belief(state), into)
        self.history = refiltered
        self.state = dataclasses.replace(self.state, **consensus.prior_pairs(chain))
        return True

    def _estimate(self) -> Report:
        if self.state is not None:
            return self._fuse()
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
        return self._report(1e3 * (time.perf_counter() - start), screened)

    def _fuse(self) -> Report:
        """Consensus: the last round's average, then the fused belief (with the target
        pass: the first pass's robots, the second's targets)."""
        start = time.perf_counter()
        self._average()
        self.belief = consensus.fused_belief(self.state)
        heard = self.last_heard
        if self.first_pass is not None:
            (first, heard), self.first_pass = self.first_pass, None
            self.belief = Belief(
                first.robot_mean, first.robot_cov, self.belief.target_mean, self.belief.target_cov
            )
        lag = self.scenario.team.consensus_lag
        if lag and self.raw is not None:
            past = _Past(self.step, self.state, self.raw, self.into)
            self.history = [*self.history, past][-lag:]
        else:
            self.history = []
        self.state = None
        # Other robots' fixes reach their own filters, not this one: the plan counts them
        # as the scenario's model does; this robot's own as its gate decided.
        self.gps_used = np.ones(len(self.members), dtype=bool)
        self.gps_used[self.position] = self.screened.used[self.position]
        report = self._report(self.estimate_ms + 1e3 * (time.perf_counter() - start), self.screened)
        start = time.perf_counter()
        self._rehorizon(heard)  # (the first pass's records: they hold the robot block)
        self.estimate_ms = 1e3 * (time.perf_counter() - start)  # counted in the next step
        return report

    def _rehorizon(self, heard: list[Consensus]) -> None:
        """``team.horizon``: a robot keeps in its belief only the robots and targets
        within the horizon of its own estimate (and known to within it). Bodies it holds
        that are farther are
        marginalised out (rows and columns dropped); bodies a neighbour holds within the
        horizon (by the neighbour's estimate) that it lacks are added with the first such
        neighbour's prior marginal, uncorrelated with the rest of its belief (it knows
        nothing of the correlation; the next rounds' averages then relate them)."""
        horizon = self.scenario.team.horizon
        if horizon is None:
            return
        b = self.belief
        me = b.robot_mean[self.position]

        def near(means, covs) -> np.ndarray:
            """Which bodies (means (K, >= 2), covariances (K, >= 2, >= 2)) are within
            the horizon, and known to within it: a body whose position variance exceeds
            horizon^2 (an unobserved target at its prior) is not known to be near at
            all."""
            gap = means[:, :2] - me
            within = np.einsum("ki,ki->k", gap, gap) <= horizon**2
            return within & (covs[:, 0, 0] + covs[:, 1, 1] <= horizon**2)

        def robot_blocks(cov) -> np.ndarray:  # (R, 2, 2) of a robot block (2R, 2R)
            n = cov.shape[0] // 2
            return cov.reshape(n, 2, n, 2)[np.arange(n), :, np.arange(n)]

        close = near(b.robot_mean, robot_blocks(b.robot_cov))
        close[self.position] = True
        keep = np.flatnonzero(close).tolist()
        keep_targets = np.flatnonzero(near(b.target_mean, b.target_cov)).tolist()
        added: dict[int, tuple] = {}
        added_targets: dict[int, tuple] = {}
        for record in sorted(heard, key=lambda r: r.origin):
            lacking = set(record.members) - set(self.members) - self.gone - set(added)
            if lacking:  # the neighbour's belief in moments (only when it is needed)
                cov = np.linalg.inv(record.prior_robots)
                mean = (cov @ record.prior_robots_vector).reshape(-1, 2)
                blocks = robot_blocks(cov)
                close = near(mean, blocks)
                for k, r in enumerate(record.members):
                    if r in lacking and close[k]:
                        added[r] = (mean[k], blocks[k])
            held = set(self.targets) | set(added_targets)
            lacking_targets = [k for k, t in enumerate(record.targets) if t not in held]
            if lacking_targets:  # (one batched inverse)
                t_covs = np.linalg.inv(record.prior_targets[lacking_targets])
                vectors = record.prior_targets_vector[lacking_targets]
                t_means = np.array([c @ v for c, v in zip(t_covs, vectors, strict=True)])
                for k in np.flatnonzero(near(t_means, t_covs)):
                    added_targets[record.targets[lacking_targets[k]]] = (t_means[k], t_covs[k])
        if (
            len(keep) == len(self.members)
            and len(keep_targets) == len(self.targets)
            and not added
            and not added_targets
        ):
            return
        members = sorted([self.members[k] for k in keep] + list(added))
        old = {r: k for k, r in enumerate(self.members)}
        n = len(members)
        robot_mean, robot_cov = np.zeros((n, 2)), np.zeros((2 * n, 2 * n))
        kept = [k for k, r in enumerate(members) if r in old]
        source = np.array([[2 * old[members[k]], 2 * old[members[k]] + 1] for k in kept]).ravel()
        into = np.array([[2 * k, 2 * k + 1] for k in kept]).ravel()
        robot_mean[kept] = b.robot_mean[[old[members[k]] for k in kept]]
        robot_cov[np.ix_(into, into)] = b.robot_cov[np.ix_(source, source)]
        for k, r in enumerate(members):
            if r in added:
                robot_mean[k] = added[r][0]
                robot_cov[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] = added[r][1]
        targets = sorted([self.targets[k] for k in keep_targets] + list(added_targets))
        old_t = {t: k for k, t in enumerate(self.targets)}
        d = b.target_mean.shape[1]
        target_mean, target_cov = np.zeros((len(targets), d)), np.zeros((len(targets), d, d))
        for k, t in enumerate(targets):
            if t in old_t:
                target_mean[k], target_cov[k] = b.target_mean[old_t[t]], b.target_cov[old_t[t]]
            else:
                target_mean[k], target_cov[k] = added_targets[t]
        self.belief = Belief(robot_mean, robot_cov, target_mean, target_cov)
        carry = lambda values, fill: np.array(  # noqa: E731
            [values[old[r]] if r in old else fill for r in members]
        )
        self.u_team = carry(self.u_team, np.zeros(2)).reshape(n, 2)
        self.gps_used = carry(self.gps_used, True).astype(bool)
        self.gate.rejected_in_row = carry(self.gate.rejected_in_row, 0).astype(int)
        self.members, self.targets = members, targets
        self._configure_team()

    def _report(self, estimate_ms: float, screened) -> Report:
        b = self.belief
        return Report(
            origin=self.robot,
            step=self.step,
            members=list(self.members),
            targets=list(self.targets),
            robot_mean=b.robot_mean,
            robot_cov=b.robot_cov,
            target_mean=b.target_mean,
            target_cov=b.target_cov,
            estimate_ms=estimate_ms,
            packets=len(self.packets),
            gps_used=screened.used.tolist(),
            gps_rejected=screened.rejected.tolist(),
            rejected=self._take_rejected(),
        )

    def _take_rejected(self) -> dict[str, int]:
        counts, self.rejected = dict(self.rejected), Counter()
        return counts

    def _measurements(self) -> Measurements:
        """The packets held, as the centralized loop's arrays: row i = member i's
        readings; a robot whose packet is missing contributes no measurement."""
        n, m = len(self.members), self.belief.n_targets
        index = {g: i for i, g in enumerate(self.members)}
        target_index = {t: k for k, t in enumerate(self.targets)}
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
            for t, reading in zip(packet.target_ids, packet.target_z, strict=True):
                if t in target_index:
                    targets[i, target_index[t]], targets_valid[i, target_index[t]] = reading, True
        return Measurements(gps, gps_valid, robots, robots_valid, targets, targets_valid)
