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
  answers :class:`Lost` with an :class:`Ack`; a robot whose world token goes exits. A
  token whose key does not name a robot of the team is ignored.

Only the team joins: the router and every robot's listener admit only sessions that
present the run's credentials (Zenoh's user-password authentication; a secret made at
start, handed to each robot process through its spawn arguments, never on a command line,
and checked against a dictionary file readable by this user alone, removed at the end).
An outside session is refused at the door. Behind it, whatever a session sends is checked
before it is used: a payload that fails to decode, a record of the wrong kind for its key
(only world events on ``event``, only answers on ``reply``), an answer whose ``origin`` is
not the robot of its key, a second answer to one request, or an event out of its turn
(its sequence number must be the next one; :mod:`safetrack.team.protocol`) is dropped and
counted, never raised (network.csv, summary.json).

The radio is emulated beside the world (it needs the true positions), so the robots'
broadcasts travel robot -> world -> robots here; on real robots they would publish to each
other directly and this transport's world side would not exist.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import queue
import shutil
import struct
import sys
import tempfile
import time
import uuid
from collections import Counter
from multiprocessing.process import BaseProcess
from typing import TYPE_CHECKING, Any

from safetrack import zenoh_session
from safetrack.errors import SafetrackError
from safetrack.team.messages import (
    MAX_PAYLOAD,
    NODE_REPLIES,
    WORLD_EVENTS,
    Ack,
    Briefing,
    Lost,
    MessageError,
    Stop,
    decode,
    encode,
)
from safetrack.team.protocol import Phase, ProtocolError, RecordError, answers
from safetrack.zenoh_session import Credentials, free_port

if TYPE_CHECKING:
    from safetrack.team.node import RobotNode

_SEQ = struct.Struct(">Q")
START_TIMEOUT = 120.0  # s for every robot process to come up (imports and compilation)
STOP_TIMEOUT = 5.0  # s a robot gets to exit after Stop before it is killed
LOST_TIMEOUT = 10.0  # s the survivors get to report a death
LOST_NUDGE = 1.0  # s after which the world tells a survivor that has not noticed it
# Events a robot process holds unread; more are dropped (the world sends one at a time).
INBOX = 64


class TransportError(SafetrackError):
    """The robot processes could not be brought up or reached."""


def session_config(*, credentials: Credentials | None = None, **options):
    """:func:`safetrack.zenoh_session.session_config` for the team's sessions: with
    ``credentials`` it also takes no message longer than a record may be (Zenoh's own
    default is 1 GiB), so a longer one is dropped by Zenoh before it is buffered."""
    limit = MAX_PAYLOAD + 64 if credentials is not None else None
    return zenoh_session.session_config(credentials=credentials, max_message_size=limit, **options)


def frame(seq: int, record) -> bytes:
    return _SEQ.pack(seq) + encode(record)


def unframe(payload: bytes, kinds=None):
    """(sequence number, record) of a payload; :class:`MessageError` for anything else."""
    if len(payload) < _SEQ.size:
        raise MessageError("not a message: shorter than its sequence number")
    return _SEQ.unpack_from(payload)[0], decode(payload[_SEQ.size :], kinds)


def key_robot(key: str, team: int) -> int | None:
    """The robot a key's last segment names (``.../robot/<i>`` or ``.../robot/<i>/...``
    after ``prefix``), or None if it names no robot of a team of ``team`` robots."""
    part = key.rsplit("/", 1)[-1]
    # ASCII digits only, no sign, padding or more digits than any team needs
    if not (part.isascii() and part.isdigit()) or len(part) > 6 or part != str(int(part)):
        return None
    robot = int(part)
    return robot if robot < team else None


class ZenohTransport:
    name = "zenoh"

    def __init__(self, step_timeout: float, run_id: str | None = None):
        self.step_timeout = step_timeout
        self.prefix = f"safetrack/{run_id or uuid.uuid4().hex[:12]}"
        self.processes: dict[int, BaseProcess] = {}
        self.session: Any = None  # the world's zenoh.Session while started
        self.publishers: dict = {}
        self._keep: list = []  # subscribers and the world's token, alive with the session
        self.replies: queue.Queue = queue.Queue()
        self.unsolicited: list = []  # answers nobody asked for (Acks of a Lost)
        self.team = 0  # robots of the team, named 0..team-1
        self.alive: set[int] = set()
        self.dead: set[int] = set()  # tokens gone
        self.reported: set[int] = set()  # deaths already handed to the caller
        self.seq: dict[int, int] = {}  # per robot: the last event's sequence number
        self.bytes = 0
        self.timeouts = 0
        self.rejected: Counter[str] = Counter()  # what arrived and was dropped, by reason
        self.unacknowledged = 0  # survivors that never acknowledged a death
        self.folder: str | None = None  # holds the credentials' dictionary
        self.credentials: Credentials | None = None

    # -- life cycle -----------------------------------------------------------------------
    def __enter__(self) -> ZenohTransport:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self, briefings: dict[int, Briefing]) -> None:
        import zenoh

        self.team = len(briefings)
        self.folder = tempfile.mkdtemp(prefix="safetrack-")  # mode 0700
        self.credentials = Credentials.make(self.folder)
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        # A router, as ROS 2's rmw_zenoh has: it tells the robots (peers) of each other by
        # gossip, and they connect directly (peers do not forward for each other).
        self.session = zenoh.open(
            session_config(
                listen=[self.endpoint], mode="router", gossip=True, credentials=self.credentials
            )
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
                args=(self.endpoint, self.prefix, robot, self.credentials),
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
            answers_ = self._send(missing, timeout=5.0)
            missing = {r: b for r, b in missing.items() if answers_.get(r) is None}
            failed = [r for r in missing if self.processes[r].exitcode is not None]
            if failed or time.monotonic() > deadline:
                why = f"robots {failed} exited" if failed else "timeout"
                raise TransportError(
                    f"robots {sorted(missing)} did not take their briefing ({why})"
                )

    def close(self) -> None:
        for robot, process in self.processes.items():
            if process.is_alive() and robot in self.publishers:
                self.seq[robot] = self.seq.get(robot, 0) + 1
                with contextlib.suppress(Exception):
                    self.publishers[robot].put(frame(self.seq[robot], Stop("end of run")))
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
        if self.folder is not None:
            shutil.rmtree(self.folder, ignore_errors=True)
            self.folder = None

    # -- the five calls ---------------------------------------------------------------------
    def exchange(self, events: dict) -> dict:
        answers_ = self._send(events, timeout=self.step_timeout)
        self.timeouts += sum(answers_.get(r) is None for r in events if r not in self.dead)
        return answers_

    def kill(self, robot: int) -> float:
        start = time.perf_counter()
        self.processes[robot].kill()
        self.processes[robot].join()
        self.dead.add(robot)  # (the world knows it: a token of that name may outlive it)
        self._await_lost(robot)
        return time.perf_counter() - start

    def lost(self) -> set[int]:
        """Robots gone since the last call: their token withdrawn, or their process
        exited (a session holding a token of the same name cannot hide that)."""
        exited = {r for r, p in self.processes.items() if p.exitcode is not None}
        self.dead |= exited
        new = self.dead - self.reported
        for robot in sorted(new):
            self._await_lost(robot)
        return new

    # -- internals ----------------------------------------------------------------------
    def _on_reply(self, sample) -> None:
        """(Zenoh's callback thread) an answer, attributed to the robot of its key and
        decoded only if its number is one the world can be waiting for (this request's,
        the last one's, or 0: an Ack of a death); anything else is dropped and counted."""
        payload = bytes(sample.payload)
        self.bytes += len(payload)
        robot = key_robot(str(sample.key_expr).removesuffix("/reply"), self.team)
        if robot is None:
            self.rejected["wrong sender"] += 1
            return
        current = self.seq.get(robot, 0)
        if len(payload) < _SEQ.size or _SEQ.unpack_from(payload)[0] not in (
            0,
            current,
            current - 1,
        ):
            self.rejected["out of phase"] += 1
            return
        try:
            seq, record = unframe(payload, NODE_REPLIES)
        except MessageError:
            self.rejected["undecodable"] += 1
            return
        if record.origin != robot:
            self.rejected["wrong sender"] += 1
            return
        self.replies.put((seq, record))

    def _on_alive(self, sample) -> None:
        import zenoh

        robot = key_robot(str(sample.key_expr), self.team)
        if robot is None:  # a token that names no robot of the team
            return
        if sample.kind == zenoh.SampleKind.PUT:
            self.alive.add(robot)
        else:
            self.alive.discard(robot)
            self.dead.add(robot)

    def _send(self, events: dict, timeout: float) -> dict:
        """Publish one request to each robot and collect, per robot, the first answer
        that answers its event; every other reply of this request is counted. Each robot's
        events are numbered 1, 2, ... (its briefing's number starts its count again)."""
        for robot, event in sorted(events.items()):
            self.seq[robot] = self.seq.get(robot, 0) + 1
            payload = frame(self.seq[robot], event)
            self.bytes += len(payload)
            self.publishers[robot].put(payload)
        answers_: dict = {}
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
            self._file(seq, record, events, waiting, answers_)
        return answers_

    def _file(self, seq: int, record, events: dict, waiting: set, answers_: dict) -> None:
        robot = record.origin
        current = self.seq.get(robot)
        if robot in waiting and seq == current and answers(events[robot], record, robot):
            answers_[robot] = record
            waiting.discard(robot)
        elif seq == 0 and isinstance(record, Ack) and record.what.startswith("lost "):
            self.unsolicited.append(record)
        elif current is None or seq != current - 1:  # (an answer that came late is no
            self.rejected["out of phase"] += 1  # attack: it was counted as a timeout)

    def _await_lost(self, robot: int) -> None:
        """Wait until the robot's token is gone and every survivor acknowledged it; a
        survivor whose process has exited is not waited for (its own death follows). A
        survivor that has not heard of it after :data:`LOST_NUDGE` seconds is told by the
        world (its token's withdrawal can miss a peer when two robots die at once)."""
        self.reported.add(robot)
        start = time.monotonic()
        what = f"lost {robot}"
        acked = {a.origin for a in self.unsolicited if a.what == what}
        told: set[int] = set()
        while True:
            survivors = {
                r
                for r, p in self.processes.items()
                if r not in self.dead and r != robot and p.exitcode is None
            }
            if robot in self.dead and survivors <= acked:
                break
            waited = time.monotonic() - start
            if waited > LOST_TIMEOUT:  # told and silent: it will time out as it goes on
                self.unacknowledged += len(survivors - acked)
                break
            if robot in self.dead and waited > LOST_NUDGE:
                for r in sorted(survivors - acked - told):
                    self.seq[r] = self.seq.get(r, 0) + 1
                    self.publishers[r].put(frame(self.seq[r], Lost(robot)))
                    told.add(r)
            try:
                seq, record = self.replies.get(timeout=0.01)
            except queue.Empty:
                continue
            if isinstance(record, Ack) and record.what == what:
                acked.add(record.origin)
            elif seq == 0 and isinstance(record, Ack) and record.what.startswith("lost "):
                self.unsolicited.append(record)  # another death's: kept for its own wait
        self.unsolicited = [a for a in self.unsolicited if a.what != what]


def robot_process(endpoint: str, prefix: str, robot: int, credentials: Credentials) -> None:
    """A robot's process: its node behind one peer session, until Stop, a kill, Ctrl-C or
    the world's token going."""
    with contextlib.suppress(ImportError):  # (the name `ps` shows; the team extra has it)
        import setproctitle

        setproctitle.setproctitle(f"safetrack robot {robot}")
    with contextlib.suppress(KeyboardInterrupt):
        _serve(endpoint, prefix, robot, credentials)


class _Inbox:
    """What a robot process accepts from the world: decoded world events numbered one
    after the last (its briefing's number starts the count) that its node's protocol
    allows; everything else is dropped and counted on the node (its next Report carries
    the counts). Sans-IO: payloads in, answers out."""

    def __init__(self, robot: int):
        self.robot = robot
        self.node: RobotNode | None = None
        self.seq: int | None = None  # the last event's sequence number
        self.early: Counter[str] = Counter()  # dropped before the node exists

    def reject(self, reason: str) -> None:
        if self.node is None:
            self.early[reason] += 1
        else:
            self.node.reject(reason)

    def handle(self, payload: bytes) -> tuple[int, list] | None:
        """The answers to one payload and its sequence number, None to stop; (0, []) for
        a payload that was dropped."""
        from safetrack.team.node import RobotNode

        if len(payload) < _SEQ.size:
            self.reject("undecodable")
            return 0, []
        if self.seq is not None and _SEQ.unpack_from(payload)[0] != self.seq + 1:
            self.reject("out of phase")  # (not decoded: a payload's work is bounded by this)
            return 0, []
        try:
            seq, event = unframe(payload, WORLD_EVENTS)
        except MessageError:
            self.reject("undecodable")
            return 0, []
        if isinstance(event, Stop):  # in turn, between steps (or before any belief exists)
            in_turn = self.seq is not None and seq == self.seq + 1
            if self.node is None or (in_turn and self.node.protocol.phase is Phase.IDLE):
                return None
            self.reject("out of phase")
            return 0, []
        if isinstance(event, Briefing):  # (again while no step began: the world resends)
            started = self.node is not None and self.node.protocol.step is not None
            if event.robot != self.robot or started:
                self.reject("out of phase")
                return 0, []
            if self.node is None:
                try:
                    self.node = RobotNode(event)
                    self.node.warm_up()
                except Exception as error:  # noqa: BLE001 - a briefing it cannot take
                    self.node = None
                    self.reject("bad record")
                    _complain(self.robot, f"a briefing it could not take ({error!r})")
                    return 0, []
                self.node.rejected.update(self.early)
            self.seq = seq
            return seq, [Ack(self.robot, "briefed")]
        if self.node is None or self.seq is None or seq != self.seq + 1:
            self.reject("out of phase")
            return 0, []
        try:
            out = self.node.handle(event)
        except RecordError:
            self.reject("bad record")
            return 0, []
        except ProtocolError:
            self.reject("out of phase")
            return 0, []
        except Exception as error:  # noqa: BLE001 - a process never dies of what it is sent
            # (its phase moved on before the failure: the next event is the next one)
            self.seq = seq
            self.reject("failed")
            _complain(self.robot, f"{type(event).__name__} failed ({error!r})")
            return 0, []
        self.seq = seq
        return seq, out


def _complain(robot: int, what: str) -> None:
    print(f"safetrack robot {robot}: {what}", file=sys.stderr, flush=True)


def _withdrawn(world: _Inbox, key: str, prefix: str, robot: int) -> list | None:
    """A liveliness token withdrawn: None if it was the world's (the run is over), else
    what the robot's node answers (a peer's death, once briefed; nothing otherwise)."""
    if key == f"{prefix}/alive/world":
        return None
    node = world.node
    if node is None:  # (not briefed yet: a death means nothing to it)
        return []
    peer = key_robot(key, node.sizes.robots)
    if peer is None or peer == robot or key != f"{prefix}/alive/robot/{peer}":
        return []
    return node.handle(Lost(peer))


def _serve(endpoint: str, prefix: str, robot: int, credentials: Credentials) -> None:
    import zenoh

    inbox: queue.Queue = queue.Queue()
    overflow = [0]  # events refused while the inbox was full

    def offer(sample) -> None:  # (Zenoh's callback thread)
        if inbox.qsize() >= INBOX:
            overflow[0] += 1
        else:
            inbox.put(("event", bytes(sample.payload)))

    # Listening on an ephemeral loopback port, for the other robots' direct links.
    session = zenoh.open(
        session_config(
            listen=["tcp/127.0.0.1:0"], connect=[endpoint], gossip=True, credentials=credentials
        )
    )
    keep: list[Any] = []  # the subscribers and the token, alive with the session
    try:
        keep += [
            session.declare_subscriber(f"{prefix}/robot/{robot}/event", offer),
            session.liveliness().declare_subscriber(
                f"{prefix}/alive/**",
                lambda s: inbox.put(("alive", str(s.key_expr), s.kind)),
                history=True,
            ),
        ]
        publisher = session.declare_publisher(f"{prefix}/robot/{robot}/reply")
        keep.append(session.liveliness().declare_token(f"{prefix}/alive/robot/{robot}"))
        world = _Inbox(robot)
        while True:
            try:
                item = inbox.get(timeout=START_TIMEOUT)
            except queue.Empty:
                return  # nobody has spoken for too long: the world is gone
            if item[0] == "alive":
                _, key, kind = item
                if kind != zenoh.SampleKind.DELETE:
                    continue
                answers = _withdrawn(world, key, prefix, robot)
                if answers is None:
                    return
                for answer in answers:
                    publisher.put(frame(0, answer))
                continue
            while overflow[0]:
                overflow[0] -= 1
                world.reject("out of phase")
            handled = world.handle(item[1])
            if handled is None:
                return
            seq, out = handled
            for answer in out:
                publisher.put(frame(seq, answer))
    finally:
        keep.clear()
        session.close()
