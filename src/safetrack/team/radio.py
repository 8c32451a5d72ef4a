"""The emulated radio (simulation only, beside the world; reference 7.1).

A broadcast of robot i reaches robot j when both are alive, their *true* distance is at
most the radio range (``safety.comm_range``) and a seeded draw does not drop it
(probability ``network.loss``). Each sub-round draws one uniform number per ordered pair
of the whole team, whatever is sent, so the stream (and so every run) depends only on
the scenario and its seed. On real robots the real network takes this place.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from safetrack.team.messages import encode

# The radio's own random stream: SeedSequence([seed, RADIO_STREAM]).
RADIO_STREAM = 1


@dataclass
class RadioCounts:
    """What one step's sub-rounds sent and delivered."""

    messages_sent: int = 0  # non-empty broadcasts
    messages_delivered: int = 0  # (broadcast, receiver) deliveries
    messages_dropped: int = 0  # (broadcast, receiver in range) lost to the loss draw
    bytes_delivered: int = 0  # encoded bytes of the delivered broadcasts
    # Encoded bytes each robot put on the air (a broadcast counts once, however many
    # robots hear it).
    bytes_sent: dict[int, int] = field(default_factory=dict)

    def add(self, other: RadioCounts) -> None:
        for name in self.__dataclass_fields__:
            if name != "bytes_sent":
                setattr(self, name, getattr(self, name) + getattr(other, name))
        for robot, size in other.bytes_sent.items():
            self.bytes_sent[robot] = self.bytes_sent.get(robot, 0) + size


class Radio:
    def __init__(self, n_robots: int, comm_range: float, loss: float, seed: int):
        self.n = n_robots
        self.comm_range = comm_range
        self.loss = loss
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, RADIO_STREAM]))

    def deliver(
        self, broadcasts: dict[int, list], positions: np.ndarray, alive: np.ndarray
    ) -> tuple[dict[int, list], RadioCounts]:
        """One sub-round: broadcasts (sender -> records) at the true positions (N, 2);
        returns every live robot's inbox (records in sender order) and the counts."""
        draws = self.rng.random((self.n, self.n))
        delta = positions[:, None, :] - positions[None, :, :]
        in_range = np.einsum("ijk,ijk->ij", delta, delta) <= self.comm_range**2
        inbox: dict[int, list] = {j: [] for j in np.flatnonzero(alive).tolist()}
        counts = RadioCounts()
        for sender in sorted(broadcasts):
            records = broadcasts[sender]
            if not records or not alive[sender]:
                continue
            counts.messages_sent += 1
            size = len(encode_records(records))
            counts.bytes_sent[sender] = counts.bytes_sent.get(sender, 0) + size
            for receiver in inbox:
                if receiver == sender or not in_range[sender, receiver]:
                    continue
                if draws[sender, receiver] < self.loss:
                    counts.messages_dropped += 1
                    continue
                inbox[receiver].extend(records)
                counts.messages_delivered += 1
                counts.bytes_delivered += size
        return inbox, counts


def encode_records(records: list) -> bytes:
    """A broadcast as it goes on the air: its records, one after the other."""
    return b"".join(encode(record) for record in records)
