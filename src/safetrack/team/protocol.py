"""The order of the world's events to a robot node, as a state machine (reference 7.2).

Like h11's ``_state.py``: the phases a node goes through in a step and the events each
phase allows, in one table. :meth:`Protocol.advance` checks an event against it before the
node acts on it, and raises :class:`ProtocolError` for an event out of order (a repeated
or skipped sub-round, an event of another step or phase): the node's state is then
untouched, and the process running it drops the event and counts it.

One step, from ``IDLE`` (briefed, or the last step reported)::

    IDLE --Round(t, plan, 1)--> PLAN --Round(t, plan, r + 1)--> PLAN
    PLAN --EndPhase(t, plan)--> ACTED --Sensed(t)--> SENSED
    SENSED --Round(t, estimate, 1)--> ESTIMATE --Round(t, estimate, r + 1)--> ESTIMATE
    ESTIMATE --Round(t, consensus, 1)--> CONSENSUS --Round(t, consensus, r + 1)--> CONSENSUS
    ESTIMATE or CONSENSUS --EndPhase(t, estimate)--> IDLE

t is the step after the last one reported (1 first). Step 0, the measurement before the
first move, enters at ``Sensed(0)`` from a node that has done no step. ``Lost`` is allowed
in every phase (membership changes wait for the next step); ``Stop`` only in ``IDLE``.
"""

from __future__ import annotations

import enum

from safetrack.errors import SafetrackError
from safetrack.team.messages import (
    Ack,
    Action,
    Briefing,
    Broadcast,
    EndPhase,
    Lost,
    Report,
    Round,
    Sensed,
    Stop,
)

# What the world sends a briefed node (:meth:`RobotNode.handle`), and what the node sends
# back: the world's events are answered one each (a Stop by nothing), a sub-round by a
# Broadcast, the end of planning by an Action, the end of estimation by a Report.
Event = Round | EndPhase | Sensed | Lost | Stop
Reply = Broadcast | Action | Report | Ack


class ProtocolError(SafetrackError):
    """An event that the node's phase does not allow."""


class RecordError(ProtocolError):
    """A record whose contents do not fit the team (an id outside it, a size that does not
    match its bodies)."""


class Phase(enum.Enum):
    IDLE = "idle"  # briefed, or the last step reported: waiting for the next step
    PLAN = "plan"  # planning sub-rounds
    ACTED = "acted"  # its Action sent: waiting for its own readings
    SENSED = "sensed"  # its readings taken: waiting for the estimation sub-rounds
    ESTIMATE = "estimate"  # relaying the step's packets
    CONSENSUS = "consensus"  # consensus rounds (team.estimation: consensus)
    STOPPED = "stopped"


# phase -> (event kind, its phase field or None) -> the phase it leads to. A Round must be
# the phase's next sub-round (1 when the phase is entered); every event but the first
# Round of a step must be of the node's current step.
TRANSITIONS: dict[Phase, dict[tuple[type, str | None], Phase]] = {
    Phase.IDLE: {(Round, "plan"): Phase.PLAN, (Sensed, None): Phase.SENSED},
    Phase.PLAN: {(Round, "plan"): Phase.PLAN, (EndPhase, "plan"): Phase.ACTED},
    Phase.ACTED: {(Sensed, None): Phase.SENSED},
    Phase.SENSED: {(Round, "estimate"): Phase.ESTIMATE},
    Phase.ESTIMATE: {
        (Round, "estimate"): Phase.ESTIMATE,
        (Round, "consensus"): Phase.CONSENSUS,
        (EndPhase, "estimate"): Phase.IDLE,
    },
    Phase.CONSENSUS: {(Round, "consensus"): Phase.CONSENSUS, (EndPhase, "estimate"): Phase.IDLE},
    Phase.STOPPED: {},
}


class Protocol:
    """Where one node is in the step: its phase, step and the last sub-round's number."""

    def __init__(self, consensus: bool):
        self.consensus = consensus  # consensus rounds follow the estimation sub-rounds
        self.phase = Phase.IDLE
        self.step: int | None = None  # the step in progress or last reported; None: none
        self.round = 0  # the last sub-round of the current phase

    def advance(self, event: Event) -> None:
        """Check ``event`` against the table and move on; :class:`ProtocolError` (and no
        change) when the current phase does not allow it."""
        if isinstance(event, Lost):
            if self.phase is Phase.STOPPED:
                raise ProtocolError("Lost after Stop")
            return
        if isinstance(event, Stop):
            if self.phase is not Phase.IDLE:
                raise ProtocolError(f"Stop in phase {self.phase.value}")
            self.phase = Phase.STOPPED
            return
        kind = type(event)
        key = (kind, getattr(event, "phase", None))
        following = TRANSITIONS[self.phase].get(key)
        if following is None or (following is Phase.CONSENSUS and not self.consensus):
            raise ProtocolError(f"{_name(event)} in phase {self.phase.value}")
        if kind is Sensed and self.phase is Phase.IDLE and self.step is not None:
            raise ProtocolError(f"Sensed of step {event.step} before that step's planning")
        step = self._expected_step(kind)
        if event.step != step:
            raise ProtocolError(f"{_name(event)} of step {event.step}: expected step {step}")
        if isinstance(event, Round):
            expected = self.round + 1 if following is self.phase else 1
            if event.round != expected:
                raise ProtocolError(f"{_name(event)}: expected sub-round {expected}")
            self.round = event.round
        else:
            self.round = 0
        self.phase, self.step = following, step

    def _expected_step(self, kind: type) -> int:
        if self.phase is not Phase.IDLE:
            assert self.step is not None
            return self.step
        if kind is Sensed:  # the measurement before the first move (step 0)
            return 0
        return 1 if self.step is None else self.step + 1


def _name(event: Event) -> str:
    phase = getattr(event, "phase", None)
    return f"{type(event).__name__}({phase})" if phase else type(event).__name__


def answers(event: Event | Briefing, reply: object, robot: int) -> bool:
    """Is ``reply`` the answer robot ``robot`` owes the world for ``event``: the right
    kind, from that robot, of that step, phase and sub-round?"""
    if getattr(reply, "origin", None) != robot:
        return False
    if isinstance(event, Round):
        return isinstance(reply, Broadcast) and (reply.step, reply.phase, reply.round) == (
            event.step,
            event.phase,
            event.round,
        )
    if isinstance(event, EndPhase):
        kind = Action if event.phase == "plan" else Report
        return isinstance(reply, kind) and reply.step == event.step
    what = {Sensed: "sensed {0.step}", Briefing: "briefed", Lost: "lost {0.robot}"}.get(type(event))
    return what is not None and isinstance(reply, Ack) and reply.what == what.format(event)
