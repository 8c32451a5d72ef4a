"""Transports move the world's events to the robot nodes and their answers back; they
decide nothing (reference 7.1). Every transport has the same five calls:

- ``start(briefings)``: bring up one node per robot (robot -> :class:`Briefing`);
- ``exchange(events)``: robot -> event in, robot -> its answer out (None when a robot did
  not answer within ``team.step_timeout``);
- ``kill(robot)``: kill the robot's node; returns once every survivor's membership says it
  is gone, with the seconds that took;
- ``lost()``: robots that died on their own since the last call (and the survivors know);
- ``close()``: stop every node; also on error and Ctrl-C (they are context managers).

``memory`` runs the nodes in this process, in index order; every message still goes
through the codec, so what a node sees is exactly what it would see over the network.
``zenoh`` (:mod:`safetrack.team.zenoh_transport`) runs one process per robot.
"""

from __future__ import annotations

from safetrack.errors import InputError
from safetrack.team.messages import Briefing, Lost, decode, encode
from safetrack.team.node import RobotNode


class MemoryTransport:
    name = "memory"

    def __init__(self):
        self.nodes: dict[int, RobotNode] = {}
        self.bytes = 0  # world <-> node traffic, encoded

    def __enter__(self) -> MemoryTransport:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self, briefings: dict[int, Briefing]) -> None:
        for robot, briefing in sorted(briefings.items()):
            self.nodes[robot] = RobotNode(self._through(briefing))

    def exchange(self, events: dict) -> dict:
        return {
            robot: self._through(self.nodes[robot].handle(self._through(event))[0])
            for robot, event in sorted(events.items())
        }

    def kill(self, robot: int) -> float:
        del self.nodes[robot]
        self.exchange({survivor: Lost(robot) for survivor in self.nodes})
        return 0.0

    def lost(self) -> set[int]:
        return set()

    def close(self) -> None:
        self.nodes.clear()

    def _through(self, record):
        payload = encode(record)
        self.bytes += len(payload)
        return decode(payload)


def make_transport(kind: str, step_timeout: float):
    if kind == "zenoh":
        try:
            import zenoh  # noqa: F401
        except ImportError:
            raise InputError(
                "team.transport: zenoh needs the `team` extra (pip install 'safetrack[team]')"
            ) from None
        from safetrack.team.zenoh_transport import ZenohTransport

        return ZenohTransport(step_timeout)
    return MemoryTransport()
