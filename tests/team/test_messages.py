"""Team-mode messages: plain versioned msgpack records that round-trip exactly."""

import msgpack
import pytest

from safetrack.team import messages
from safetrack.team.messages import (
    Action,
    Briefing,
    Broadcast,
    Choice,
    EndPhase,
    Lost,
    MessageError,
    Packet,
    Report,
    Round,
    Sensed,
    decode,
    encode,
)

PACKET = Packet(
    2, 7, [0.1, 1 / 3], [0, 1], [[1e-300, -2.5], [3.0, 4.0]], [4], [[5.5, -3.14]], [0.7, -1e-17]
)
CHOICE = Choice(1, 7, 3, [0.0, 1.0])
RECORDS = [
    PACKET,
    CHOICE,
    Round(7, "estimate", 2, [PACKET, CHOICE]),
    EndPhase(7, "plan", [CHOICE]),
    Sensed(7, PACKET),
    Lost(3),
    Broadcast(2, 7, "plan", 1, [CHOICE, PACKET], False),
    Action(2, 7, [0.1, 0.2], [0.3, 0.4], 1.5, 0.5, "solved", "pessimistic", 1.0, 0.0, "a;b"),
    Report(
        2,
        7,
        [0, 2],
        [[1.0, 2.0], [3.0, 4.0]],
        [[1.0, 0.0], [0.0, 1.0]],
        [[1.0, 2.0]],
        [[[1.0, 0.0], [0.0, 1.0]]],
        3.0,
        4,
        [True, False],
        1,
    ),
    Briefing(0, [0, 1], {"name": "x", "steps": 3}, [[0.0, 0.0]], [[1.0]], [[0.0, 0.0]], [[[1.0]]]),
]


@pytest.mark.parametrize("record", RECORDS, ids=lambda r: type(r).__name__)
def test_round_trip_is_exact(record):
    assert decode(encode(record)) == record  # floats are IEEE doubles on the wire


def test_wire_form_is_plain_and_versioned():
    data = msgpack.unpackb(encode(Round(1, "plan", 1, [CHOICE])), raw=False)
    assert data["kind"] == "Round" and data["v"] == messages.VERSION
    assert data["inbox"][0] == {
        "kind": "Choice",
        "v": 2,
        "origin": 1,
        "step": 7,
        "candidate": 3,
        "u_des": [0.0, 1.0],
    }


@pytest.mark.parametrize(
    "payload",
    [
        b"\xc1",  # not msgpack
        msgpack.packb({"kind": "Round", "v": 99, "step": 1}),  # another version
        msgpack.packb({"kind": "Teleport", "v": 1}),  # unknown record
        msgpack.packb({"kind": "Lost", "v": 1, "robot": 1, "extra": 2}),  # unknown field
        msgpack.packb([1, 2]),
    ],
)
def test_bad_bytes_are_refused(payload):
    with pytest.raises(MessageError):
        decode(payload)


def test_no_pickle_in_team_mode():
    import re
    from pathlib import Path

    for path in Path(messages.__file__).parent.glob("*.py"):
        assert not re.search(
            r"import (cloud)?pickle|pickle\.(dumps?|loads?)\(", path.read_text()
        ), path
