"""The emulated radio: true-distance range, seeded loss, counts."""

import numpy as np

from safetrack.team.messages import Choice
from safetrack.team.radio import Radio, RadioCounts, encode_records

POSITIONS = np.array([[0.0, 0.0], [5.0, 0.0], [20.0, 0.0]])  # robot 2 out of everyone's range


def broadcasts():
    return {i: [Choice(i, 1, i, [0.0, 0.0])] for i in range(3)}


def test_range_and_counts():
    radio = Radio(3, comm_range=10.0, loss=0.0, seed=0)
    inbox, counts = radio.deliver(broadcasts(), POSITIONS, np.ones(3, dtype=bool))
    assert [r.origin for r in inbox[0]] == [1] and [r.origin for r in inbox[1]] == [0]
    assert inbox[2] == []
    assert counts.messages_sent == 3 and counts.messages_delivered == 2
    assert counts.messages_dropped == 0
    size = len(encode_records(broadcasts()[0]))
    assert counts.bytes_delivered == 2 * size
    # Sent: once per broadcast, heard or not (robot 2 speaks to nobody).
    assert counts.bytes_sent == {i: len(encode_records(broadcasts()[i])) for i in range(3)}
    twice = RadioCounts()
    twice.add(counts)
    twice.add(counts)
    assert twice.bytes_sent == {i: 2 * v for i, v in counts.bytes_sent.items()}
    assert twice.messages_sent == 6


def test_dead_robots_neither_send_nor_receive():
    radio = Radio(3, comm_range=100.0, loss=0.0, seed=0)
    alive = np.array([True, False, True])
    inbox, counts = radio.deliver(broadcasts(), POSITIONS, alive)
    assert set(inbox) == {0, 2} and [r.origin for r in inbox[0]] == [2]
    assert counts.messages_sent == 2 and counts.messages_delivered == 2


def test_loss_rate_and_determinism():
    n, rounds, loss = 6, 400, 0.3
    positions = np.zeros((n, 2)) + np.arange(n)[:, None]
    every = {i: [Choice(i, 1, 0, [0.0, 0.0])] for i in range(n)}

    def run(seed):
        radio = Radio(n, 100.0, loss, seed)
        out = [radio.deliver(every, positions, np.ones(n, dtype=bool)) for _ in range(rounds)]
        return [{j: [r.origin for r in v] for j, v in inbox.items()} for inbox, _ in out], out

    first, out = run(5)
    dropped = sum(c.messages_dropped for _, c in out)
    pairs = rounds * n * (n - 1)
    # Binomial(12000, 0.3): the standard deviation is 50; 5 sigma.
    assert abs(dropped - loss * pairs) < 5 * np.sqrt(pairs * loss * (1 - loss))
    assert sum(c.messages_delivered for _, c in out) == pairs - dropped
    assert run(5)[0] == first and run(6)[0] != first
