"""What a robot node and the world do with hostile input, without a network: the codec
refuses each malformed record on its own check, the protocol refuses each event out of
order and leaves the node untouched, a robot process's inbox drops and counts what does
not belong and answers the world's own events exactly as without it, and the world
clips and counts the answers it cannot trust."""

import dataclasses

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from team.test_messages import PACKET, RECORDS, consensus_record
from team.test_node import Recording

from safetrack.config import Scenario, load_scenario
from safetrack.team.launch import run_team
from safetrack.team.messages import (
    MAX_ARRAY,
    Ack,
    Action,
    Broadcast,
    EndPhase,
    Lost,
    MessageError,
    Report,
    Round,
    Sensed,
    Stop,
    decode,
    encode,
)
from safetrack.team.node import RobotNode
from safetrack.team.protocol import Phase, Protocol, ProtocolError, RecordError
from safetrack.team.transport import MemoryTransport
from safetrack.team.zenoh_transport import _Inbox, frame, key_robot, unframe

# -- the codec: each check refuses on its own ----------------------------------------------


def wire(record) -> dict:
    return msgpack.unpackb(encode(record), raw=False)


def pack(data) -> bytes:
    return msgpack.packb(data, use_bin_type=True)


def test_a_record_failing_exactly_one_check_is_refused_with_that_check_named():
    good = wire(PACKET)
    assert decode(pack(good)) == PACKET  # the base record passes every check
    cases = {
        "version": ({**good, "v": good["v"] - 1}, "version"),
        "unknown field": ({**good, "colour": 3}, "unknown field 'colour'"),
        "missing field": ({k: v for k, v in good.items() if k != "gps"}, "missing"),
        "int as str": ({**good, "origin": "2"}, r"Packet\.origin"),
        "bool as int": ({**good, "step": True}, r"Packet\.step"),
        "float as str": ({**good, "gps": ["0.1", 0.2]}, r"Packet\.gps"),
        "nan in a list": ({**good, "u": [float("nan"), 0.0]}, r"Packet\.u"),
        "inf in a row": ({**good, "robot_z": [[float("inf"), 0.0], [1.0, 2.0]]}, "robot_z"),
        "row not a list": ({**good, "target_z": [5.5]}, "target_z"),
        "kind not a name": ({**good, "kind": ["Packet"]}, "not a version"),
    }
    for name, (data, message) in cases.items():
        with pytest.raises(MessageError, match=message):
            decode(pack(data))
        assert name


def test_records_nest_one_level_and_only_the_kinds_their_field_holds():
    inner = wire(Round(7, "plan", 1, []))
    with pytest.raises(MessageError, match="a Round is not allowed here"):
        decode(pack({**wire(Round(7, "plan", 1, [])), "inbox": [inner]}))
    with pytest.raises(MessageError, match="a Report is not allowed here"):
        decode(encode(RECORDS[-2]), kinds={"Round"})
    with pytest.raises(MessageError, match="a Choice is not allowed here"):
        decode(pack({**wire(Sensed(7, PACKET)), "readings": wire(RECORDS[1])}))


@pytest.mark.parametrize(
    "change, message",
    [
        ({"shape": [MAX_ARRAY, MAX_ARRAY]}, "entries, more than"),
        ({"shape": [1 << 40]}, "bad shape"),
        ({"shape": [-4, 4]}, "bad shape"),
        ({"shape": [2, 2, 2, 2]}, "bad shape"),
        ({"data": b"\x00" * 7}, "whole number"),
        ({"data": [1.0]}, "must be bytes"),
        ({"data": np.full(10, np.nan).tobytes()}, "finite"),
        ({"index": np.array([10**6], "<u4").tobytes(), "data": b"\x00" * 8}, "outside"),
        ({"shape": [3, 4]}, "not \\(..., n, n\\)"),
        ({"shape": [0, 1 << 22, 1 << 22], "data": b""}, "side must be at most"),  # no entries
    ],
)
def test_an_array_is_checked_against_its_bytes_before_anything_is_allocated(change, message):
    data = wire(consensus_record())
    data["prior_robots"] = {**data["prior_robots"], **change}
    with pytest.raises(MessageError, match=message):
        decode(pack(data))


def test_sparse_arrays_cannot_make_a_small_payload_large():
    """An indexed array's bytes say nothing of its size: a payload's arrays share one
    budget of doubles, so five empty 2048 x 2048 ones (a few hundred bytes) are refused."""
    data = wire(consensus_record())
    empty = {"dtype": "<f8", "shape": [2048, 2048], "symmetric": True, "index": b"", "data": b""}
    record = {**data, "novel_robots": empty}
    assert len(pack(record)) < 2000
    decode(pack(wire(Round(7, "consensus", 1, [])) | {"inbox": [record] * 3}))  # within it
    with pytest.raises(MessageError, match="hold more than"):
        decode(pack(wire(Round(7, "consensus", 1, [])) | {"inbox": [record] * 5}))


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_any_bytes_decode_to_a_record_or_a_message_error(payload):
    try:
        decode(payload)
    except MessageError:
        pass


_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=5)
    | st.binary(max_size=16),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=4), inner),
    max_leaves=12,
)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(RECORDS + [consensus_record()]), st.data())
def test_a_record_with_any_field_replaced_decodes_or_is_refused_never_raises(record, data):
    fields = wire(record)
    name = data.draw(st.sampled_from(sorted(fields)))
    fields[name] = data.draw(_values)
    try:
        decode(pack(fields))
    except MessageError:
        pass


def test_keys_name_robots_only_as_plain_numbers_of_the_team():
    assert key_robot("safetrack/x/alive/robot/3", 5) == 3
    for key in ("a/robot/zz", "a/robot/-1", "a/robot/03", "a/robot/5", "a/robot/²", "a/robot/"):
        assert key_robot(key, 5) is None
    assert key_robot("a/robot/" + "9" * 5000, 5) is None


# -- the protocol: events out of order are refused, the node untouched -------------------


def recorded(scenario, robot=2):
    recording = Recording(robot=robot)
    run_team(scenario, transport=recording)
    return recording


@pytest.fixture(scope="module")
def consensus_run():
    data = load_scenario("paper-n4m5", steps=4).model_dump(mode="json")
    data["team"] = {**data["team"], "estimation": "consensus", "consensus_rounds": 2}
    return recorded(Scenario.model_validate(data))


@pytest.fixture(scope="module")
def flood_run():
    return recorded(load_scenario("paper-n4m5", steps=4, loss=0.2))


def test_the_world_s_own_events_follow_the_table(consensus_run, flood_run):
    for run, consensus in ((consensus_run, True), (flood_run, False)):
        protocol = Protocol(consensus)
        for event in run.events:
            protocol.advance(event)
        assert protocol.phase is Phase.IDLE and protocol.step == 4


def _illegal(events):
    """(the events before it, an event out of order there), for each kind of disorder."""
    first_plan = next(k for k, e in enumerate(events) if isinstance(e, Round) and e.step == 1)
    plan_2 = next(k for k, e in enumerate(events) if isinstance(e, EndPhase) and e.step == 1)
    round_1 = events[first_plan]
    yield "a skipped sub-round", first_plan, dataclasses.replace(round_1, round=2)
    yield "another step", first_plan, dataclasses.replace(round_1, step=2)
    yield "estimate while planning", first_plan + 1, Round(1, "estimate", 1)
    yield "readings while planning", first_plan + 1, Sensed(1, dataclasses.replace(PACKET))
    yield "a report asked early", first_plan + 1, EndPhase(1, "estimate")
    yield "stop mid-step", first_plan + 1, Stop("injected")
    yield "a second step 0", first_plan, Sensed(0, PACKET)
    yield "planning again", plan_2 + 1, Round(1, "plan", 1)


def test_every_event_out_of_order_raises_and_leaves_the_node_as_it_was(consensus_run):
    events, expected = consensus_run.events, consensus_run.answers
    for name, at, bad in _illegal(events):
        node = RobotNode(consensus_run.briefing)
        for event in events[:at]:
            node.handle(event)
        with pytest.raises(ProtocolError):
            node.handle(bad)
        answers = [node.handle(event)[0] for event in events[at:]]
        assert [timeless(a) for a in answers] == [timeless(a) for a in expected[at:]], name


def test_readings_that_are_not_the_robot_s_own_are_refused(flood_run):
    node = RobotNode(flood_run.briefing)
    sensed = flood_run.events[0]
    assert isinstance(sensed, Sensed)
    for readings in (
        dataclasses.replace(sensed.readings, origin=1),
        dataclasses.replace(sensed.readings, robot_ids=[7], robot_z=[[1.0, 1.0]]),
        dataclasses.replace(sensed.readings, target_z=[[1.0]] * len(sensed.readings.target_ids)),
    ):
        with pytest.raises(RecordError):
            node.handle(Sensed(0, readings))
    assert node.protocol.phase is Phase.IDLE and node.protocol.step is None


def timeless(record) -> bytes:
    """A record's bytes without its wall times and drop counts (what differs between
    runs; bytes, since records holding arrays do not compare with ==)."""
    if isinstance(record, Action):
        record = dataclasses.replace(record, plan_ms=0.0, safety_ms=0.0)
    if isinstance(record, Report):
        record = dataclasses.replace(record, estimate_ms=0.0, rejected={})
    return encode(record)


# -- a robot process's inbox: hostile payloads dropped, counted, and nothing else moved -----


def hostile_payloads(seq, event):
    """What an insider might put on a robot's event key beside the world's event number
    ``seq``: garbage, the wrong kinds, stale and repeated numbers, the wrong phase."""
    yield b"\x00garbage"
    yield b"\x00\x00"
    yield frame(seq, RECORDS[-2])  # a Report: not a world event
    yield frame(seq - 1, event)  # replayed
    yield frame(seq + 1, Stop("injected"))  # a stop mid-run
    yield frame(seq + 1, Round(99, "estimate", 1, [PACKET]))  # the wrong step and phase
    yield frame(seq + 1, Lost(-3))  # a robot outside the team (a Lost it ignores)
    bad = dataclasses.replace(PACKET, origin=0, step=getattr(event, "step", 0), target_ids=[99])
    yield frame(seq + 5, Round(getattr(event, "step", 0), "estimate", 1, [bad]))


def test_an_inbox_drops_what_does_not_belong_and_answers_the_world_as_before(flood_run):
    inbox = _Inbox(robot=2)
    seq, out = inbox.handle(frame(1, flood_run.briefing))
    assert (seq, out) == (1, [Ack(2, "briefed")])
    answers, sent = [], 1
    for event in flood_run.events:
        sent += 1
        for payload in hostile_payloads(sent, event):
            assert inbox.handle(payload) == (0, [])
        got_seq, out = inbox.handle(frame(sent, event))
        assert got_seq == sent
        answers.extend(out)
    reports = [a for a in answers if isinstance(a, Report)]
    assert [timeless(a) for a in answers] == [timeless(a) for a in flood_run.answers]
    rejected = sum(sum(r.rejected.values()) for r in reports)
    assert rejected == 8 * len(flood_run.events)  # each counted once, in the next Report
    assert {k for r in reports for k in r.rejected} >= {"undecodable", "out of phase"}
    assert inbox.handle(frame(sent + 1, Stop("end of run"))) is None  # the world's own stop


def test_an_event_out_of_turn_is_dropped_before_it_is_decoded(flood_run):
    inbox = _Inbox(robot=2)
    inbox.handle(frame(1, flood_run.briefing))
    # 3 instead of 2: counted out of phase, never decoded (these bytes would not decode)
    assert inbox.handle((3).to_bytes(8, "big") + b"\xc1" * 1000) == (0, [])
    assert inbox.node.rejected == {"out of phase": 1}


def test_a_briefing_for_another_robot_or_after_the_start_is_refused(flood_run):
    inbox = _Inbox(robot=2)
    assert inbox.handle(frame(1, dataclasses.replace(flood_run.briefing, robot=3))) == (0, [])
    assert inbox.node is None and inbox.early["out of phase"] == 1
    inbox.handle(frame(1, flood_run.briefing))
    inbox.handle(frame(2, flood_run.events[0]))
    assert inbox.handle(frame(3, flood_run.briefing)) == (0, [])


def test_a_relayed_record_that_does_not_fit_the_team_is_dropped_and_counted(flood_run):
    node = RobotNode(flood_run.briefing)
    node.handle(flood_run.events[0])  # its readings of step 0
    bad = [
        dataclasses.replace(PACKET, origin=0, step=0, robot_ids=[0], robot_z=[[0.0, 0.0]]),
        dataclasses.replace(PACKET, origin=1, step=0, target_ids=[0, 0]),
        dataclasses.replace(PACKET, origin=3, step=0, u=[1.0, 2.0, 3.0]),
        dataclasses.replace(PACKET, origin=3, step=0, u=[25.0, 0.0]),  # past u_max
        dataclasses.replace(PACKET, origin=1, step=0, gps=[1e100, 0.0]),  # finite, absurd
        dataclasses.replace(PACKET, origin=0, step=0, target_z=[[1e155, 0.0]]),
    ]
    node.handle(Round(0, "estimate", 1, bad))
    assert node.rejected["bad record"] == 6 and node.packets.keys() == {2}


# -- the world: answers it cannot trust are dropped or clipped ----------------------------


class Lying(MemoryTransport):
    """The memory transport with robot 1's Actions asking 25 m a step, robot 2's Reports
    naming a robot outside the team and robot 3 answering planning rounds with readings
    of another step."""

    def exchange(self, events):
        answers = super().exchange(events)
        for robot, answer in answers.items():
            if robot == 1 and isinstance(answer, Action):
                answers[robot] = dataclasses.replace(answer, u=[25.0, 0.0])
            if robot == 2 and isinstance(answer, Report) and answer.step >= 2:
                answers[robot] = dataclasses.replace(answer, members=[2, 99, 0, 1])
            if robot == 3 and isinstance(answer, Broadcast) and answer.phase == "plan":
                stale = dataclasses.replace(PACKET, origin=3, step=answer.step - 1)
                answers[robot] = dataclasses.replace(answer, records=[stale])
        return answers


def test_the_world_clips_inputs_and_drops_answers_that_do_not_fit():
    scenario = load_scenario("paper-n4m5", steps=5)
    result = run_team(scenario, transport=Lying())
    u_max = scenario.robots.u_max
    assert np.all(np.linalg.norm(result.u, axis=2) <= u_max * (1 + 1e-12))
    np.testing.assert_allclose(result.u[:, 1], [[u_max, 0.0]] * 5)
    moved = np.linalg.norm(np.diff(result.true_robots, axis=0), axis=2)
    assert moved.max() <= u_max + 5 * scenario.model.robot_process_std  # (motion noise)
    rows = result.network[1:]
    assert [r["inputs_clipped"] for r in rows] == [1] * 5
    assert sum(r["replies_rejected"] for r in rows) >= 4 + 5  # robot 2's reports, robot 3's
    assert result.team["rejected_by_world"] == {
        "bad record": sum(r["replies_rejected"] for r in rows)
    }
    assert result.team["inputs_clipped"] == 5


def test_team_warns_when_it_dropped_or_clipped_anything(tmp_path, capsys, monkeypatch):
    from safetrack.cli import main
    from safetrack.team import transport

    monkeypatch.setattr(transport, "MemoryTransport", Lying)
    out = tmp_path / "out"
    assert main(["team", "paper-n4m5", "--steps", "3", "--out", str(out), "--quiet"]) == 0
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("safetrack: warning: the robots dropped 0 records and the world ")
    assert line.endswith("3 inputs were clipped to u_max (network.csv, summary.json)")


def test_an_honest_team_drops_and_clips_nothing(flood_run, consensus_run):
    for scenario in (
        load_scenario("paper-n5m5", steps=4, loss=0.2),
        load_scenario("team-n20m20-range", steps=3),
    ):
        result = run_team(scenario)
        for column in ("records_rejected", "replies_rejected", "inputs_clipped"):
            assert all(row[column] == 0 for row in result.network), column


# -- membership: every robot lost ends the run cleanly -------------------------------------


def test_every_robot_lost_ends_the_run_with_the_steps_done(tmp_path, capsys):
    from safetrack.cli import main

    data = load_scenario("paper-n4m5", steps=10).model_dump(mode="json")
    data["failures"] = [{"robot": r, "step": 4} for r in range(4)]
    path = tmp_path / "all-lost.yaml"
    import yaml

    path.write_text(yaml.safe_dump(data))
    out = tmp_path / "out"
    assert main(["team", str(path), "--out", str(out), "--no-animation", "--quiet"]) == 0
    assert "all robots lost at step 4; wrote the 3 steps done" in capsys.readouterr().err
    import json

    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 3 and summary["team"]["ended"] == "all robots lost at step 4"
    assert len((out / "metrics.csv").read_text().splitlines()) == 1 + 4
    import safetrack

    again = safetrack.load_run(out)  # and it reads back, to be drawn again
    assert again.team["ended"] == "all robots lost at step 4" and len(again.metrics) == 4


def test_unframe_refuses_a_payload_shorter_than_its_number():
    with pytest.raises(MessageError):
        unframe(b"\x00\x01")
