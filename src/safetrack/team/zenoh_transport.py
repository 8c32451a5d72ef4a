"""The Zenoh transport: every robot node a Zenoh peer session in its own process.

The world's session is a router listening on ``tcp/127.0.0.1:PORT`` (a free port), as
ROS 2's rmw_zenoh has one; each robot process, a peer, is started with the ``spawn``
method (a process forked from one holding a session hangs in ``zenoh.open``), connects to
it and listens on an ephemeral loopback port. Multicast scouting is off; gossip through
the router tells the peers of each other, and they link directly (peers do not forward
for each other), so every robot sees every other robot's liveliness token. Nothing leaves
the loopback interface. Keys, under ``safetrack/<run-id>/``:

- ``robot/<i>/event``: the world's events to robot i; ``robot/<i>/reply``: its answers.
  Each payload is an 8-byte big-endian sequence number (0 for a message nobody asked for)
  followed by one msgpack record of :mod:`safetrack.team.messages`.
- ``alive/world``, ``alive/robot/<i>``: liveliness tokens. A robot learns that a peer died
  when its token goes (milliseconds after a kill, one lease after a silent peer) and
  answers :class:`Lost` with an :class:`Ack`; a robot whose world token goes exits.

The radio is emulated beside the world (it needs the true positions), so the robots'
broadcasts travel robot -> world -> robots here; on real robots they would publish to each
other directly and this transport's world side would not exist.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import queue
import socket
import struct
import time
import uuid

from safetrack.errors import SafetrackError
from safetrack.team.messages import Ack, Briefing, Lost, Stop, decode, encode

_SEQ = struct.Struct(">Q")
START_TIMEOUT = 120.0  # s for every robot process to come up (imports and compilation)
STOP_TIMEOUT = 5.0  # s a robot gets to exit after Stop before it is killed
LOST_TIMEOUT = 10.0  # s the survivors get to report a death


class TransportError(SafetrackError):
    """The robot processes could not be brought up or reached."""


def session_config(
    listen: list[str] = (), connect: list[str] = (), mode: str = "peer", gossip: bool = False
):
    """A session on explicit endpoints, with multicast scouting off (and gossip unless
    asked for: it only tells peers of endpoints they already could reach)."""
    import zenoh

    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", json.dumps(gossip))
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return config


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def frame(seq: int, record) -> bytes:
    return _SEQ.pack(seq) + encode(record)


def unframe(payload: bytes):
    return _SEQ.unpack_from(payload)[0], decode(payload[_SEQ.size :])


class ZenohTransport:
    name = "zenoh"

    def __init__(self, step_timeout: float, run_id: str | None = None):
        self.step_timeout = step_timeout
        self.prefix = f"safetrack/{run_id or uuid.uuid4().hex[:12]}"
        self.processes: dict[int, multiprocessing.Process] = {}
        self.session = None
        self.publishers: dict = {}
        self._keep: list = []  # subscribers and the world's token, alive with the session
        self.replies: queue.Queue = queue.Queue()
        self.unsolicited: list = []  # answers nobody asked for (Acks of a Lost)
        self.alive: set[int] = set()
        self.dead: set[int] = set()  # tokens gone
        self.reported: set[int] = set()  # deaths already handed to the caller
        self.seq = 0
        self.bytes = 0
        self.timeouts = 0

    # -- life cycle -----------------------------------------------------------------------
    def __enter__(self) -> ZenohTransport:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self, briefings: dict[int, Briefing]) -> None:
        import zenoh

        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        # A router, as ROS 2's rmw_zenoh has: it tells the robots (peers) of each other by
        # gossip, and they connect directly (peers do not forward for each other).
        self.session = zenoh.open(
            session_config(listen=[self.endpoint], mode="router", gossip=True)
        )
        self._keep = [
            self.session.declare_subscriber(f"{self.prefix}/robot/*/reply", self._on_reply),
            self.session.liveliness().declare_subscriber(
                f"{self.prefix}/alive/robot/*", self._on_alive, history=True
            ),
            self.session.liveliness().declare_token(f"{self.prefix}/alive/world"),
        ]
        context = multiprocessing.get_context("spawn")
        for robot in sorted(briefings):
            process = context.Process(
                target=robot_process,
                args=(self.endpoint, self.prefix, robot),
                name=f"safetrack-robot-{robot}",
                daemon=True,
            )
            process.start()
            self.processes[robot] = process
        self.publishers = {
            robot: self.session.declare_publisher(f"{self.prefix}/robot/{robot}/event")
            for robot in briefings
        }
        deadline = time.monotonic() + START_TIMEOUT
        while self.alive != set(briefings):
            failed = [r for r, p in self.processes.items() if p.exitcode is not None]
            if failed or time.monotonic() > deadline:
                raise TransportError(f"robot processes did not come up: {failed or 'timeout'}")
            time.sleep(0.01)
        # A briefing is answered by an Ack once the node is built and warm; resend until it
        # is (a subscriber's declaration can trail the token by a moment).
        missing = dict(briefings)
        while missing:
            answers = self._send(missing, timeout=5.0)
            missing = {r: b for r, b in missing.items() if answers.get(r) is None}
            if time.monotonic() > deadline:
                raise TransportError(f"robots {sorted(missing)} did not take their briefing")

    def close(self) -> None:
        for robot, process in self.processes.items():
            if process.is_alive() and robot in self.publishers:
                with contextlib.suppress(Exception):
                    self.publishers[robot].put(frame(0, Stop("end of run")))
        deadline = time.monotonic() + STOP_TIMEOUT
        for process in self.processes.values():
            process.join(max(deadline - time.monotonic(), 0.0))
            if process.is_alive():
                process.kill()
                process.join()
        self.processes.clear()
        if self.session is not None:
            self._keep.clear()
            self.session.close()
            self.session = None

    # -- the five calls ---------------------------------------------------------------------
    def exchange(self, events: dict) -> dict:
        answers = self._send(events, timeout=self.step_timeout)
        self.timeouts += sum(answers.get(r) is None for r in events if r not in self.dead)
        return answers

    def kill(self, robot: int) -> float:
        start = time.perf_counter()
        self.processes[robot].kill()
        self.processes[robot].join()
        self._await_lost(robot)
        return time.perf_counter() - start

    def lost(self) -> set[int]:
        new = self.dead - self.reported
        for robot in sorted(new):
            self._await_lost(robot)
        return new

    # -- internals ----------------------------------------------------------------------
    def _on_reply(self, sample) -> None:
        payload = bytes(sample.payload)
        self.bytes += len(payload)
        self.replies.put(unframe(payload))

    def _on_alive(self, sample) -> None:
        import zenoh

        robot = int(str(sample.key_expr).rsplit("/", 1)[1])
        if sample.kind == zenoh.SampleKind.PUT:
            self.alive.add(robot)
        else:
            self.alive.discard(robot)
            self.dead.add(robot)

    def _send(self, events: dict, timeout: float) -> dict:
        self.seq += 1
        for robot, event in sorted(events.items()):
            payload = frame(self.seq, event)
            self.bytes += len(payload)
            self.publishers[robot].put(payload)
        answers: dict = {}
        deadline = time.monotonic() + timeout
        waiting = set(events)
        while waiting - self.dead:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            try:
                seq, record = self.replies.get(timeout=min(left, 0.05))
            except queue.Empty:
                continue
            if seq == self.seq and record.origin in waiting:
                answers[record.origin] = record
                waiting.discard(record.origin)
            elif seq == 0:
                self.unsolicited.append(record)
        return answers

    def _await_lost(self, robot: int) -> None:
        """Wait until the robot's token is gone and every survivor acknowledged it."""
        self.reported.add(robot)
        survivors = {r for r in self.processes if r not in self.dead and r != robot}
        deadline = time.monotonic() + LOST_TIMEOUT
        what = f"lost {robot}"
        acked = {a.origin for a in self.unsolicited if a.what == what}
        while robot not in self.dead or not survivors <= acked:
            if time.monotonic() > deadline:
                raise TransportError(
                    f"robot {robot}'s death was not noticed by {survivors - acked}"
                )
            try:
                seq, record = self.replies.get(timeout=0.01)
            except queue.Empty:
                continue
            if isinstance(record, Ack) and record.what == what:
                acked.add(record.origin)
            survivors -= self.dead
        self.unsolicited = [a for a in self.unsolicited if a.what != what]


def robot_process(endpoint: str, prefix: str, robot: int) -> None:
    """A robot's process: its node behind one peer session, until Stop, a kill, Ctrl-C or
    the world's token going."""
    with contextlib.suppress(KeyboardInterrupt):
        _serve(endpoint, prefix, robot)


def _serve(endpoint: str, prefix: str, robot: int) -> None:
    import zenoh

    from safetrack.team.node import RobotNode

    inbox: queue.Queue = queue.Queue()
    # Listening on an ephemeral loopback port, for the other robots' direct links.
    session = zenoh.open(
        session_config(listen=["tcp/127.0.0.1:0"], connect=[endpoint], gossip=True)
    )
    try:
        keep = [
            session.declare_subscriber(
                f"{prefix}/robot/{robot}/event", lambda s: inbox.put(("event", bytes(s.payload)))
            ),
            session.liveliness().declare_subscriber(
                f"{prefix}/alive/**",
                lambda s: inbox.put(("alive", str(s.key_expr), s.kind)),
                history=True,
            ),
        ]
        publisher = session.declare_publisher(f"{prefix}/robot/{robot}/reply")
        keep.append(session.liveliness().declare_token(f"{prefix}/alive/robot/{robot}"))
        node = None
        while True:
            try:
                item = inbox.get(timeout=START_TIMEOUT)
            except queue.Empty:
                return  # nobody has spoken for too long: the world is gone
            if item[0] == "alive":
                _, key, kind = item
                if kind != zenoh.SampleKind.DELETE:
                    continue
                if key.endswith("/alive/world"):
                    return
                peer = int(key.rsplit("/", 1)[1])
                if node is not None and peer != robot:
                    for answer in node.handle(Lost(peer)):
                        publisher.put(frame(0, answer))
                continue
            seq, event = unframe(item[1])
            if isinstance(event, Stop):
                return
            if isinstance(event, Briefing):
                if node is None:
                    node = RobotNode(event)
                    node.warm_up()
                publisher.put(frame(seq, Ack(robot, "briefed")))
                continue
            for answer in node.handle(event):
                publisher.put(frame(seq, answer))
    finally:
        keep = None
        session.close()
