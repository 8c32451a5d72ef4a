"""A thin TCP bridge in front of the Foxglove SDK's WebSocket server that also admits
clients asking for the protocol's older name (docs/reference.md 9).

The SDK's server completes a handshake only for the subprotocols ``foxglove.sdk.v1`` (and
``foxglove.sdk.v1.1``) and takes no option to accept others; Lichtblick and older Foxglove
apps ask for ``foxglove.websocket.v1``, the same protocol under its first name. The bridge
listens on the user's port and hands each connection to the SDK's server on a loopback
port of its own. When a client offers ``foxglove.websocket.v1`` and none of the SDK's
names, the bridge asks the server for ``foxglove.sdk.v1`` and tells the client that its own
name was chosen; every other byte passes unchanged both ways. The rewrite keeps the
handshake valid: Sec-WebSocket-Accept depends on the client's key only.

What a connection can ask of the bridge is bounded: at most ``MAX_CLIENTS`` at once, a
handshake header of at most ``MAX_HEADER_BYTES`` that must arrive within
``HANDSHAKE_TIMEOUT_S``; after the handshake it copies with back-pressure (a slow client
slows its own reads from the server, whose per-client backlog then drops old messages),
and closes a connection whose client leaves sent data unread for ``STALL_TIMEOUT_S`` or
that moves nothing either way for ``IDLE_TIMEOUT_S``, so idle clients cannot hold every
slot.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import threading

LEGACY = "foxglove.websocket.v1"
SDK_SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.sdk.v1.1")
MAX_CLIENTS = 16
MAX_HEADER_BYTES = 16 * 1024
# s a client may leave sent data unread, and a connection may move nothing at all, before
# it is closed (a slot held by a client that never reads is freed for another)
STALL_TIMEOUT_S = 10.0
IDLE_TIMEOUT_S = 120.0
HANDSHAKE_TIMEOUT_S = 10.0
_CHUNK = 64 * 1024
_HEADER = b"sec-websocket-protocol"


def _offered(head: bytes) -> list[str]:
    """The subprotocols a request's (or reply's) header block names, in order."""
    names = []
    for line in head.split(b"\r\n")[1:]:
        key, _, value = line.partition(b":")
        if key.strip().lower() == _HEADER:
            names += [v.strip() for v in value.decode("latin-1").split(",") if v.strip()]
    return names


def _with_subprotocol(head: bytes, name: str) -> bytes:
    """``head`` with its Sec-WebSocket-Protocol lines replaced by one naming ``name``."""
    lines = head[: -len(b"\r\n\r\n")].split(b"\r\n")
    kept = [lines[0]] + [
        line for line in lines[1:] if line.partition(b":")[0].strip().lower() != _HEADER
    ]
    kept.append(b"Sec-WebSocket-Protocol: " + name.encode("latin-1"))
    return b"\r\n".join(kept) + b"\r\n\r\n"


def rewrite_request(head: bytes) -> tuple[bytes, bool]:
    """The request to pass on, and whether the reply must name ``foxglove.websocket.v1``."""
    offered = _offered(head)
    if LEGACY in offered and not any(name in offered for name in SDK_SUBPROTOCOLS):
        return _with_subprotocol(head, SDK_SUBPROTOCOLS[0]), True
    return head, False


def rewrite_reply(head: bytes) -> bytes:
    """The server's handshake reply as a ``foxglove.websocket.v1`` client expects it (a
    refusal, which names no subprotocol, passes unchanged)."""
    if SDK_SUBPROTOCOLS[0] in _offered(head):
        return _with_subprotocol(head, LEGACY)
    return head


async def _copy(source: asyncio.StreamReader, sink: asyncio.StreamWriter, seen: list) -> None:
    """Bytes from source to sink until either closes; ``seen[0]``: the loop time of the
    last bytes moved. A sink that takes nothing for ``STALL_TIMEOUT_S`` ends the copy."""
    while data := await source.read(_CHUNK):
        seen[0] = asyncio.get_running_loop().time()
        sink.write(data)
        await asyncio.wait_for(sink.drain(), STALL_TIMEOUT_S)


async def _idle(seen: list) -> None:
    """Returns once no bytes moved either way for ``IDLE_TIMEOUT_S``."""
    loop = asyncio.get_running_loop()
    while (left := seen[0] + IDLE_TIMEOUT_S - loop.time()) > 0:
        await asyncio.sleep(left)


class Bridge:
    """Listens on 127.0.0.1:``port`` (0: a free port; ``.port`` is the one bound) and
    forwards to 127.0.0.1:``upstream``; ``stop()`` closes every connection and the port.
    Raises OSError (or OverflowError) when the port cannot be bound."""

    def __init__(self, port: int, upstream: int):
        self.upstream = upstream
        self._listener = socket.create_server(("127.0.0.1", port))
        self.port = self._listener.getsockname()[1]
        self._loop = asyncio.new_event_loop()
        self._tasks: set[asyncio.Task] = set()
        self._server = self._loop.run_until_complete(
            asyncio.start_server(self._connection, sock=self._listener, limit=MAX_HEADER_BYTES)
        )
        self._thread = threading.Thread(
            target=self._loop.run_forever, name="foxglove-bridge", daemon=True
        )
        self._thread.start()

    async def _connection(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter):
        task = asyncio.current_task()
        self._tasks.add(task)
        upstream_writer = None
        try:
            if len(self._tasks) > MAX_CLIENTS:
                return
            head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), HANDSHAKE_TIMEOUT_S)
            request, legacy = rewrite_request(head)
            upstream_reader, upstream_writer = await asyncio.open_connection(
                "127.0.0.1", self.upstream, limit=MAX_HEADER_BYTES
            )
            upstream_writer.write(request)
            await upstream_writer.drain()
            reply = await asyncio.wait_for(
                upstream_reader.readuntil(b"\r\n\r\n"), HANDSHAKE_TIMEOUT_S
            )
            writer.write(rewrite_reply(reply) if legacy else reply)
            await writer.drain()
            seen = [asyncio.get_running_loop().time()]
            copies = [
                asyncio.ensure_future(_copy(reader, upstream_writer, seen)),
                asyncio.ensure_future(_copy(upstream_reader, writer, seen)),
                asyncio.ensure_future(_idle(seen)),
            ]
            try:  # one side closing, stalling or both idling ends the connection
                await asyncio.wait(copies, return_when=asyncio.FIRST_COMPLETED)
            finally:
                for copy in copies:
                    copy.cancel()
                await asyncio.gather(*copies, return_exceptions=True)
        except (OSError, TimeoutError, asyncio.IncompleteReadError, asyncio.LimitOverrunError):
            pass  # a client that breaks the handshake or hangs up is dropped, not an error
        finally:
            for stream in (upstream_writer, writer):
                if stream is not None:
                    stream.close()
            self._tasks.discard(task)

    def stop(self) -> None:
        async def close():
            self._server.close()
            await asyncio.sleep(0)  # a connection accepted just now starts its task
            while self._tasks:  # (until none is left, however late it started)
                for task in list(self._tasks):
                    task.cancel()
                await asyncio.gather(*list(self._tasks), return_exceptions=True)
                await asyncio.sleep(0)
            await self._server.wait_closed()
            await asyncio.sleep(0)  # lets the closed transports release their sockets

        with contextlib.suppress(Exception):
            asyncio.run_coroutine_threadsafe(close(), self._loop).result(timeout=10)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=10)
        self._listener.close()
        if not self._thread.is_alive():
            self._loop.close()
