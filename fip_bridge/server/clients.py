"""What the server keeps per WebSocket client (its subscription, message budgets and bounded
send queue), a rate-limited logger (python-osc's root-logger warnings routed through it),
and the viewer's HTTP replies on the WebSocket port."""

from __future__ import annotations

import asyncio
import contextlib
import http
import ipaddress
import logging
import socket
import time
from collections import deque
from pathlib import Path

from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.protocol import State
from websockets.http11 import Response

from ..outputs import protocol as proto

log = logging.getLogger("fip_bridge.server")


# Per-client budgets (token buckets): generous for a person dragging a slider or a tool
# pinging, far below a flood. Beyond them: one error, then close 1008.
MSG_RATE, MSG_BURST = 200.0, 400.0                 # messages per second
BYTE_RATE, BYTE_BURST = 512 * 1024.0, 1024 * 1024.0  # bytes per second
COMMAND_RATE, COMMAND_BURST = 20.0, 40.0   # state changes per second (ms of work each)
SERVER_COMMAND_RATE, SERVER_COMMAND_BURST = 100.0, 200.0   # all clients together
MAX_REPLIES = 32      # acks, errors, pongs waiting per client; the oldest dropped beyond
STALL_S = 5.0         # nothing sent for this long while messages wait: disconnected
SEND_BUFFER = 128 * 1024  # per client socket (Linux doubles it): a few seconds of frames


class Budget:
    """A token bucket: ``rate`` per second, at most ``burst`` saved up."""

    def __init__(self, rate: float, burst: float):
        self.rate, self.burst, self.level, self.t = rate, burst, burst, None

    def take(self, n: float, now: float) -> bool:
        if self.t is not None:
            self.level = min(self.burst, self.level + (now - self.t) * self.rate)
        self.t = now
        if self.level < n:
            return False
        self.level -= n
        return True


class Client:
    """One WebSocket connection: its subscription, budgets and bounded send queue.

    The queue holds three kinds, each bounded: frames (at most ``maxlen``; the oldest
    dropped), keyed messages (``hello``, ``performers``, a performer's ``status`` or
    ``calibration``: a newer one replaces the queued one with its key, so at most one each)
    and replies (acks, errors, pongs: at most ``MAX_REPLIES``, the oldest dropped)."""

    def __init__(self, ws, maxlen: int, clock=time.monotonic):
        self.ws, self.maxlen, self.clock = ws, maxlen, clock
        self.queue: deque[list] = deque()       # [kind, key, msg]; kind "f" | "k" | "r"
        self._keyed: dict = {}
        self._frames = self._replies = 0
        self.wake = asyncio.Event()
        self.dropped = 0          # frames
        self.dropped_control = 0  # replies beyond the cap and replaced keyed messages
        self.sent = 0
        self.sent_direct = 0      # of them written straight through (no pump hop)
        self.last_sent = clock()
        self.aborted = False      # disconnected as stalled; the handler is finishing
        self.msgs = Budget(MSG_RATE, MSG_BURST)
        self.bytes = Budget(BYTE_RATE, BYTE_BURST)
        self.commands = Budget(COMMAND_RATE, COMMAND_BURST)
        self.performers: tuple[int, ...] | None = None
        self.convention, self.status, self.positions = "unity", False, False
        self.on_sent = None       # called after a frame is written (the app's profile mark)
        self._idle = False        # the pump waits for work: nothing of ours is mid-send
        # the write-through needs the sans-I/O connection of websockets' asyncio API
        self._direct = all(hasattr(ws, a) for a in ("protocol", "send_data", "transport"))

    def wants(self, pid: int) -> bool:
        return self.performers is None or pid in self.performers

    def admit(self, nbytes: int, now: float) -> bool:
        """Whether a message of ``nbytes`` from this client is within its budgets."""
        return self.msgs.take(1.0, now) and self.bytes.take(float(nbytes), now)

    def limit_send_buffer(self) -> None:
        """No multi-MB autotuned kernel buffer: a client that stops reading fills this one
        within seconds and shows as stalled."""
        sock = self.ws.transport.get_extra_info("socket")
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER)

    async def close_over_budget(self, pump: asyncio.Task) -> None:
        """Past its message or byte rate: one error, then close 1008 (policy violation)."""
        pump.cancel()
        await asyncio.gather(pump, return_exceptions=True)
        try:
            await asyncio.wait_for(self.ws.send(proto.encode_error(
                "rate_limited", f"more than {MSG_RATE:g} messages, {BYTE_RATE / 1024:g} KiB or "
                f"{COMMAND_RATE:g} commands per second; closing")), 1.0)
            await self.ws.close(1008, "message rate limit")
        except (ConnectionClosed, asyncio.TimeoutError):
            self.ws.transport.abort()

    def stalled(self, now: float) -> bool:
        """Messages have waited and nothing went out for ``STALL_S``: it is not reading."""
        return bool(self.queue) and now - self.last_sent > STALL_S

    def put(self, msg: bytes, frame: bool = False, key=None) -> None:
        if not self.queue:
            self.last_sent = self.clock()   # the stall clock runs while messages wait
        if key is not None:
            entry = self._keyed.get(key)
            if entry is not None:
                entry[2] = msg              # coalesce: the client only needs the latest
                self.dropped_control += 1
                return
            entry = ["k", key, msg]
            self._keyed[key] = entry
        elif frame:
            if self._write_through(msg):
                return
            if self._frames >= self.maxlen:
                self._remove("f")
                self.dropped += 1
            self._frames += 1
            entry = ["f", None, msg]
        else:
            if self._replies >= MAX_REPLIES:
                self._remove("r")
                self.dropped_control += 1
            self._replies += 1
            entry = ["r", None, msg]
        self.queue.append(entry)
        self.wake.set()

    def _write_through(self, msg: bytes) -> bool:
        """A frame for an idle client with an empty kernel-side backlog goes straight to its
        socket, saving the hop to the pump task (a quarter of a millisecond here). Anything
        else waits in the queue, so the order of messages and the back-pressure (drops,
        the stall clock) stay the pump's."""
        ws = self.ws
        if self.queue or not self._idle or not self._direct or ws.send_in_progress is not None:
            return False
        if ws.protocol.state is not State.OPEN or ws.transport.get_write_buffer_size():
            return False
        ws.protocol.send_binary(msg)
        ws.send_data()
        self.sent += 1
        self.sent_direct += 1
        self.last_sent = self.clock()
        if self.on_sent is not None:
            self.on_sent()
        return True

    def _remove(self, kind: str) -> None:
        for i, e in enumerate(self.queue):
            if e[0] == kind:
                del self.queue[i]
                self._count(e, -1)
                return

    def _count(self, e: list, d: int) -> None:
        if e[0] == "f":
            self._frames += d
        elif e[0] == "r":
            self._replies += d
        else:
            del self._keyed[e[1]]

    async def pump(self, on_sent=None) -> None:
        self.on_sent = on_sent
        while True:
            while not self.queue:
                self.wake.clear()
                self._idle = True
                try:
                    await self.wake.wait()
                finally:
                    self._idle = False
            e = self.queue.popleft()
            self._count(e, -1)
            await self.ws.send(e[2])
            self.sent += 1
            self.last_sent = self.clock()
            if on_sent is not None and e[0] == "f":
                on_sent()


class RateLog:
    """At most one log line per key per ``every`` seconds (malformed input must not flood)."""

    def __init__(self, every: float = 5.0):
        self.every, self.last = every, {}

    def __call__(self, key: str, msg: str, *args) -> None:
        now = time.monotonic()
        if now - self.last.get(key, -1e9) >= self.every:
            self.last[key] = now
            log.warning(msg, *args)


def origin_allowed(headers, host: str, port: int, allowed=()) -> bool:
    """The WebSocket ``Origin`` policy. Allowed: no ``Origin`` (Unity, Python, native
    clients; browsers always send one), an ``allowed`` entry, or this server's own pages:
    http on loopback or the listen address, or the ``Host`` the browser used when that is an
    IP literal. A host *name* in ``Host`` is not trusted: DNS rebinding lets a foreign page
    give its own name this server's address."""
    origins = headers.get_all("Origin")
    if not origins:
        return True
    origin = origins[0].lower()
    if len(origins) > 1 or origin == "null":
        return False
    if origin in allowed:
        return True
    own = {"127.0.0.1", "localhost", "[::1]"}
    if host not in ("", "0.0.0.0", "::"):
        own.add(f"[{host}]" if ":" in host else host.lower())
    if origin in {f"http://{h}:{port}" for h in own}:
        return True
    got = (headers.get("Host") or "").lower()
    name = got.rpartition(":")[0].strip("[]") if got.endswith(f":{port}") else ""
    try:
        ipaddress.ip_address(name)
    except ValueError:
        return False
    return origin == f"http://{got}"


_PYTHONOSC = str(Path(__import__("pythonosc").__file__).parent)


class _PythonOscFilter(logging.Filter):
    """python-osc warns with ``logging.warning`` (the root logger, one line per bad
    packet): its records go through the server's rate-limited log instead."""

    def __init__(self, ratelog: "RateLog"):
        super().__init__()
        self.ratelog, self.count = ratelog, 0

    def filter(self, record: logging.LogRecord) -> bool:
        if not record.pathname.startswith(_PYTHONOSC):
            return True
        self.count += 1
        self.ratelog("pythonosc", "python-osc: %s (%d such lines so far)", record.getMessage()[:200],
                     self.count)
        return False


def route_pythonosc_logs(ratelog: "RateLog") -> _PythonOscFilter:
    """Install (once per process; the latest server's rate log wins) the filter above."""
    root = logging.getLogger()
    for f in root.filters:
        if isinstance(f, _PythonOscFilter):
            f.ratelog = ratelog
            return f
    f = _PythonOscFilter(ratelog)
    root.addFilter(f)
    return f


def viewer_response(path: str):
    """The browser viewer's HTTP reply for ``path`` (404 where there is no viewer)."""
    try:
        from ..viewer import http_response
    except ImportError:
        return Response(404, "Not Found", Headers([("Content-Type", "text/plain")]), b"no viewer\n")
    r = http_response(path)
    if r is None:
        return None
    status, headers, body = r
    return Response(status, http.HTTPStatus(status).phrase, Headers(headers), body)
