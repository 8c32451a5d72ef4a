"""The protocol's table, phase by phase: in each phase exactly the events the reference
allows move the node on (7.2); every other event, of any kind, phase, step or sub-round,
raises ProtocolError and leaves the protocol, and a real node, as they were."""

import copy
import dataclasses
import itertools

import pytest
from team.test_hostile import timeless
from team.test_messages import PACKET
from team.test_node import Recording

from safetrack.config import Scenario, load_scenario
from safetrack.team.launch import run_team
from safetrack.team.messages import EndPhase, Lost, Round, Sensed, Stop
from safetrack.team.node import RobotNode
from safetrack.team.protocol import Phase, Protocol, ProtocolError

READINGS = dataclasses.replace(PACKET, origin=2)


def sensed(step):
    return Sensed(step, dataclasses.replace(READINGS, step=step))


# The way into each phase of step 1 from a fresh node, and the events each then allows,
# written out from reference 7.2 (not read off the table under test).
WAY = [
    ("idle", [], [Round(1, "plan", 1), sensed(0), Stop()]),
    ("plan", [Round(1, "plan", 1)], [Round(1, "plan", 2), EndPhase(1, "plan")]),
    ("acted", [EndPhase(1, "plan")], [sensed(1)]),
    ("sensed", [sensed(1)], [Round(1, "estimate", 1)]),
    (
        "estimate",
        [Round(1, "estimate", 1)],
        [Round(1, "estimate", 2), Round(1, "consensus", 1), EndPhase(1, "estimate")],
    ),
    ("consensus", [Round(1, "consensus", 1)], [Round(1, "consensus", 2), EndPhase(1, "estimate")]),
    ("idle", [EndPhase(1, "estimate")], [Round(2, "plan", 1), Stop()]),
    ("stopped", [Stop()], []),
]


def every_event():
    """Every kind of event, of every phase, for steps 0..3 and sub-rounds 1..3."""
    for step in range(4):
        for phase, round_ in itertools.product(("plan", "estimate", "consensus"), (1, 2, 3)):
            yield Round(step, phase, round_)
        yield EndPhase(step, "plan")
        yield EndPhase(step, "estimate")
        yield sensed(step)
    yield Stop()
    yield Lost(1)


def states(consensus):
    """(phase name, the protocol there, the events it allows), in the order of a step."""
    protocol = Protocol(consensus)
    for name, into, allowed in WAY:
        if name == "consensus" and not consensus:
            continue
        for event in into:
            protocol.advance(event)
        assert protocol.phase.value == name
        if not consensus:
            allowed = [e for e in allowed if getattr(e, "phase", None) != "consensus"]
        if name != "stopped":
            allowed = [*allowed, Lost(1)]  # membership changes may come at any time
        yield name, copy.copy(protocol), allowed


@pytest.mark.parametrize("consensus", [True, False])
def test_each_phase_allows_exactly_its_events(consensus):
    seen = set()
    for name, protocol, allowed in states(consensus):
        seen.add(name)
        for event in every_event():
            trial = copy.copy(protocol)
            where = (trial.phase, trial.step, trial.round)
            if event in allowed:
                trial.advance(event)
                continue
            with pytest.raises(ProtocolError):
                trial.advance(event)
            assert (trial.phase, trial.step, trial.round) == where, (name, event)
    assert seen == {p.value for p in Phase} - (set() if consensus else {"consensus"})


def test_step_zero_is_only_the_first_measurement():
    protocol = Protocol(consensus=False)
    for event in (sensed(0), Round(0, "estimate", 1), EndPhase(0, "estimate")):
        protocol.advance(event)
    assert (protocol.phase, protocol.step) == (Phase.IDLE, 0)
    with pytest.raises(ProtocolError):
        protocol.advance(sensed(0))  # a second step 0
    with pytest.raises(ProtocolError):
        protocol.advance(sensed(1))  # step 1's readings before its planning
    protocol.advance(Round(1, "plan", 1))
    assert (protocol.phase, protocol.step) == (Phase.PLAN, 1)


@pytest.fixture(scope="module")
def consensus_run():
    data = load_scenario("paper-n4m5", steps=2).model_dump(mode="json")
    data["team"] = {**data["team"], "estimation": "consensus", "consensus_rounds": 2}
    recording = Recording(robot=2)
    run_team(Scenario.model_validate(data), transport=recording)
    return recording


def key(event):
    return type(event), getattr(event, "phase", None)


# The kinds of event each phase allows at all (whatever their step and sub-round).
KINDS: dict = {}
for name, _, allowed in WAY:
    KINDS.setdefault(Phase(name), {key(Lost(0))}).update(key(e) for e in allowed)


def test_a_node_in_each_phase_refuses_every_other_event_and_goes_on_as_before(consensus_run):
    events, expected = consensus_run.events, consensus_run.answers
    protocol, at = Protocol(consensus=True), {}
    for k, event in enumerate(events):  # the first event the node handles in each phase
        at.setdefault(protocol.phase, k)
        protocol.advance(event)
    assert set(at) == {p for p in Phase if p is not Phase.STOPPED}
    own = events[0].readings  # (its own readings: out of order, a Sensed fails on order)
    for phase, k in at.items():
        node = RobotNode(consensus_run.briefing)
        for event in events[:k]:
            node.handle(event)
        where = (node.protocol.phase, node.protocol.step, node.protocol.round)
        refused = 0
        for event in every_event():
            if key(event) in KINDS[phase]:
                continue
            if isinstance(event, Sensed):
                event = Sensed(event.step, dataclasses.replace(own, step=event.step))
            with pytest.raises(ProtocolError):
                node.handle(event)
            assert (node.protocol.phase, node.protocol.step, node.protocol.round) == where
            refused += 1
        assert refused >= 12, phase
        answers = [node.handle(event)[0] for event in events[k:]]
        assert [timeless(a) for a in answers] == [timeless(a) for a in expected[k:]], phase
