"""Team-mode messages: plain versioned msgpack records that round-trip exactly."""

import dataclasses

import msgpack
import numpy as np
import pytest

from safetrack.team import messages
from safetrack.team.messages import (
    Action,
    Briefing,
    Broadcast,
    Choice,
    Consensus,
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
        [0],
        np.array([[1.0, 2.0], [3.0, -0.0]]),
        np.diag([1.0, 1e-300, 2.0, np.pi]),
        np.array([[1.0, 2.0]]),
        np.array([[[1.0, 0.0], [0.0, 1.0]]]),
        3.0,
        4,
        [True, False],
        [False, True],
    ),
    Briefing(0, [0, 1], {"name": "x", "steps": 3}, [[0.0, 0.0]], [[1.0]], [[0.0, 0.0]], [[[1.0]]]),
]


def same(a, b) -> bool:
    """Records equal field by field, arrays bit for bit (shape included)."""
    if type(a) is not type(b):
        return False
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            if not (isinstance(y, np.ndarray) and x.shape == y.shape):
                return False
            if x.tobytes() != y.tobytes():
                return False
        elif x != y:
            return False
    return True


@pytest.mark.parametrize("record", RECORDS, ids=lambda r: type(r).__name__)
def test_round_trip_is_exact(record):
    assert same(decode(encode(record)), record)  # floats are IEEE doubles on the wire


def test_wire_form_is_plain_and_versioned():
    data = msgpack.unpackb(encode(Round(1, "plan", 1, [CHOICE])), raw=False)
    assert data["kind"] == "Round" and data["v"] == messages.VERSION
    assert data["inbox"][0] == {
        "kind": "Choice",
        "v": messages.VERSION,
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


def consensus_record() -> Consensus:
    rng = np.random.default_rng(0)
    sym = lambda a: a + np.swapaxes(a, -1, -2)  # noqa: E731
    arrays = {
        "prior_robots": sym(rng.standard_normal((4, 4))),
        "prior_robots_vector": rng.standard_normal(4),
        "novel_robots": np.zeros((4, 4)),
        "novel_robots_vector": np.array([1e-300, -0.0, np.pi, 1 / 3]),
        "prior_targets": sym(rng.standard_normal((3, 2, 2))),
        "prior_targets_vector": rng.standard_normal((3, 2)),
        "novel_targets": sym(rng.standard_normal((3, 2, 2))),
        "novel_targets_vector": rng.standard_normal((3, 2)),
        "novel_fixes": np.stack([np.eye(2), np.zeros((2, 2))]),
        "novel_fixes_vector": np.array([[1.5, -2.0], [0.0, 0.0]]),
    }
    return Consensus(
        1,
        7,
        2,
        3,
        [0, 1],
        [0, 2, 5],
        **arrays,
        weight_robots=[0, 1],
        weights=[0.5, 0.25],
        observed=[[0, 5], []],
        target_weights=np.array([[0.5, 0.0, 1.0], [0.25, 0.25, 0.0]]),
        lag=2,
    )


def test_consensus_arrays_round_trip_bit_for_bit_as_plain_maps():
    """A Consensus record's matrices go as {dtype, shape, data} maps of little-endian
    doubles (a reader in another language needs only that) and come back bit for bit."""
    record = consensus_record()
    back = decode(encode(record))
    for f in dataclasses.fields(Consensus):
        sent, got = getattr(record, f.name), getattr(back, f.name)
        if isinstance(sent, np.ndarray):
            assert got.shape == sent.shape and got.tobytes() == sent.tobytes()
        else:
            assert got == sent
    data = msgpack.unpackb(encode(record), raw=False)
    wire = data["prior_targets_vector"]
    assert wire["dtype"] == "<f8" and wire["shape"] == [3, 2] and "symmetric" not in wire
    assert np.array_equal(
        np.frombuffer(wire["data"], "<f8").reshape(3, 2), record.prior_targets_vector
    )
    wire = data["prior_targets"]  # symmetric: the upper triangles, (a, b, c) per matrix
    assert wire["symmetric"] and wire["shape"] == [3, 2, 2]
    upper = np.frombuffer(wire["data"], "<f8").reshape(3, 3)
    np.testing.assert_array_equal(upper[:, 0], record.prior_targets[:, 0, 0])
    np.testing.assert_array_equal(upper[:, 1], record.prior_targets[:, 0, 1])
    np.testing.assert_array_equal(upper[:, 2], record.prior_targets[:, 1, 1])


def test_a_mostly_zero_symmetric_array_goes_sparse_and_comes_back_bit_for_bit():
    """Novel information touches only what a robot measured: its upper triangle goes as
    uint32 positions and the entries there (a -0.0 included), fewer bytes than dense."""
    record = consensus_record()
    novel = np.zeros((40, 40))
    novel[3:5, 3:5] = [[2.0, -1e-300], [-1e-300, np.pi]]
    novel[10, 30] = novel[30, 10] = -0.0
    record = dataclasses.replace(record, novel_robots=novel)
    data = msgpack.unpackb(encode(record), raw=False)
    wire = data["novel_robots"]
    index = np.frombuffer(wire["index"], "<u4")
    rows, cols = np.triu_indices(40)
    assert sorted(zip(rows[index], cols[index], strict=True)) == [(3, 3), (3, 4), (4, 4), (10, 30)]
    assert np.frombuffer(wire["data"], "<f8").tolist()[:3] == [2.0, -1e-300, np.pi]
    assert len(wire["data"]) + len(wire["index"]) < 8 * rows.size
    assert "index" not in data["prior_robots"]  # dense stays dense
    back = decode(encode(record))
    assert back.novel_robots.tobytes() == novel.tobytes()
    assert back.prior_robots.tobytes() == record.prior_robots.tobytes()


def test_a_consensus_array_that_is_not_one_is_refused():
    data = msgpack.unpackb(encode(consensus_record()), raw=False)
    data["prior_robots"] = [[1.0, 2.0]]  # a list, not an array map
    with pytest.raises(MessageError, match="not an array"):
        decode(msgpack.packb(data, use_bin_type=True))
