"""Thin asyncio transports: bytes from a socket or a serial port into a parser, samples out.

Every transport is ``async def run(config, on_samples, stop)``: it runs until ``stop`` is set,
calls ``on_samples(list[SensorSample])`` (on the event loop) for every non-empty batch and sends
what the parser's ``outgoing()`` holds back to where the bytes came from; a parser with timers
(SlimeVR's heartbeats) gets ``poll(now)`` every ``POLL_S``; a parser that decodes commands
(OSC's calibrate / yaw_reset) has them handed to ``config["on_commands"]`` (a list, on the
event loop; dropped when the key is absent). Transports never look inside the bytes. Common
``config`` keys:

- ``name``: the input instance, ``SensorSample.input`` (default: the format's name)
- ``clock``: receive-time clock, seconds (default ``time.monotonic``)
- ``parsers``: a list the transport appends each parser it makes to (for stats)
- ``conventions``: a dict of ``Conventions`` fields overriding the format's declared ones
  (a DIY sender in g, say)
- UDP: ``host`` (the registry's default is :func:`sensor_host`: every interface, as
  SlimeVR-Server listens, so trackers and ESP32s on the LAN reach it and their broadcast
  handshakes arrive; a transport given no host keeps to 127.0.0.1), ``port`` (0: any free
  one), ``on_ready`` (called with the bound address), ``recv_buffer`` (bytes asked for the
  kernel's receive buffer, :data:`RECV_BUFFER`), ``socket_stats`` (a dict the transport
  fills: ``recv_buffer``, the size the kernel granted, ``recv_buffer_asked``,
  ``recv_buffer_capped``, whether it granted less than asked, and ``kernel_dropped``, the
  datagrams it dropped for want of room)
- serial: ``port`` (device path), ``baudrate`` (115200), ``reconnect_s`` (0.5), ``on_ready``
  (called with the port path at start), ``on_status`` (called with ``"connected"`` /
  ``"disconnected"`` on every change)
"""

from __future__ import annotations

import asyncio
import os
import socket
import sys
import threading
import time
from collections import OrderedDict
from typing import Callable

import serial

from .wire.conventions import Conventions

MAX_PEERS = 64  # per-address parsers kept by a UDP input (the least recently heard dropped)
POLL_S = 0.25   # how often parsers with timers (SlimeVR heartbeats) get ``poll(now)``
DROPS_POLLS = 4  # read the kernel's drop count every 4th poll (1 s): /proc costs ~0.2 ms
# Bytes asked for each UDP input's kernel receive buffer. Linux's default (208 KiB, ~160 of our
# datagrams: 0.08 s of 32 performers) lost datagrams whenever a step ran long on a slow CPU.
# 1 MiB (the kernel books 2, ~1,600 datagrams) holds 0.8 s of 32 performers: enough for any
# pause, and a server that cannot keep up lags by at most that before the kernel drops (and
# the log says so). Linux caps the ask at net.core.rmem_max.
RECV_BUFFER = 1 << 20
_LINUX = sys.platform.startswith("linux")
LAN_HOST = "0.0.0.0"
HOST_ENV = "FIP_BRIDGE_SENSOR_HOST"  # overrides the default (tests keep to 127.0.0.1)


def sensor_host() -> str:
    """Where network sensor inputs listen unless their ``host`` says otherwise: every interface
    (devices reach the server over Wi-Fi), or ``$FIP_BRIDGE_SENSOR_HOST``."""
    return os.environ.get(HOST_ENV) or LAN_HOST


def _parser(config: dict, parser_cls, **kw):
    conv = config.get("conventions")
    # a parser's own options (SlimeVR's acc_frame, ...), checked where the config was read
    kw.update({k: config[k] for k in getattr(parser_cls, "config_keys", ()) if k in config})
    p = parser_cls(config.get("name"), Conventions(**conv) if conv else None, **kw)
    if "parsers" in config:
        config["parsers"].append(p)
    return p


class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self, config: dict, parser_cls, per_peer: bool, on_samples):
        self.config, self.parser_cls, self.per_peer = config, parser_cls, per_peer
        self.on_samples, self.clock = on_samples, config.get("clock", time.monotonic)
        self.on_commands = config.get("on_commands")
        self.peers: OrderedDict = OrderedDict()
        self.shared = None if per_peer else _parser(config, parser_cls)

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        parser = self.shared if self.shared is not None else self._peer(addr)
        samples = parser.feed(data, self.clock())
        for reply in parser.outgoing():
            self.transport.sendto(reply, addr)
        if samples:
            self.on_samples(samples)
        commands = parser.commands() if hasattr(parser, "commands") else None
        if commands and self.on_commands is not None:
            self.on_commands(commands)

    def poll(self) -> None:
        """Drive the parsers' timers: ``poll(now)``, then send what they queued."""
        now = self.clock()
        for addr, parser in list(self.peers.items()):
            if hasattr(parser, "poll"):
                parser.poll(now)
                for reply in parser.outgoing():
                    self.transport.sendto(reply, addr)

    def error_received(self, exc) -> None:
        pass  # ICMP "port unreachable" after a reply to a vanished peer: nothing to do

    def _peer(self, addr):
        p = self.peers.pop(addr, None)
        if p is None:
            if len(self.peers) >= MAX_PEERS:
                self.peers.popitem(last=False)
            p = _parser(self.config, self.parser_cls, fallback_id=f"{addr[0]}:{addr[1]}")
        self.peers[addr] = p
        return p


def udp_transport(parser_cls, default_port: int, per_peer: bool = False):
    """A UDP input for ``parser_cls``; ``per_peer`` gives every sender its own parser (SlimeVR:
    each tracker has its own handshake and packet numbers)."""

    async def run(config: dict, on_samples: Callable, stop: asyncio.Event) -> None:
        loop = asyncio.get_running_loop()
        host, port = config.get("host", "127.0.0.1"), int(config.get("port", default_port))
        transport, proto = await loop.create_datagram_endpoint(
            lambda: _Datagrams(config, parser_cls, per_peer, on_samples), local_addr=(host, port))
        sock, stats = transport.get_extra_info("socket"), config.get("socket_stats", {})
        want = int(config.get("recv_buffer", RECV_BUFFER))
        stats["recv_buffer"], stats["recv_buffer_asked"] = set_receive_buffer(sock, want), want
        # Linux books twice what it grants; less than that is its net.core.rmem_max cap
        stats["recv_buffer_capped"] = stats["recv_buffer"] < want * (2 if _LINUX else 1)
        polls = 0
        try:
            if "on_ready" in config:
                config["on_ready"](transport.get_extra_info("sockname"))
            while not stop.is_set():
                try:
                    await asyncio.wait_for(stop.wait(), POLL_S)
                except asyncio.TimeoutError:
                    proto.poll()
                    polls += 1
                    if polls % DROPS_POLLS == 0:
                        stats["kernel_dropped"] = kernel_drops(sock)
        finally:
            transport.close()

    run.__doc__ = f"UDP input ({parser_cls.__name__}), default port {default_port}."
    return run


def set_receive_buffer(sock, want: int) -> int:
    """Ask the kernel for a ``want``-byte receive buffer; -> the size it granted (as
    ``getsockopt`` reports it: Linux caps the ask at net.core.rmem_max, then doubles it for
    its bookkeeping)."""
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, want)
        return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    except OSError:
        return 0


def kernel_drops(sock=None, port: int | None = None) -> int | None:
    """Datagrams the kernel dropped on a UDP socket (``sock``, or the one bound to ``port``)
    because its receive buffer was full: the ``drops`` column of ``/proc/net/udp``; None
    where there is no such table (not Linux) or no such socket."""
    try:
        inode = str(os.fstat(sock.fileno()).st_ino) if sock is not None else None
    except OSError:
        return None
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            with open(table) as f:
                rows = [line.split() for line in f.readlines()[1:]]
        except OSError:
            continue
        for r in rows:
            if len(r) < 13:   # not the table's row format: nothing to read
                continue
            try:
                if r[9] == inode if inode else int(r[1].rsplit(":", 1)[1], 16) == port:
                    return int(r[12])
            except ValueError:
                continue
    return None


def serial_transport(parser_cls):
    """A serial input: pyserial blocks in a thread that hands chunks to the event loop, and
    reopens the port whenever it vanishes (USB unplugged, a pty closed) and comes back."""

    async def run(config: dict, on_samples: Callable, stop: asyncio.Event) -> None:
        loop = asyncio.get_running_loop()
        parser = _parser(config, parser_cls)
        clock = config.get("clock", time.monotonic)
        notify = config.get("on_status", lambda state: None)
        chunks: asyncio.Queue = asyncio.Queue(maxsize=1024)
        halt = threading.Event()

        def put(item) -> None:  # on the loop; a stalled consumer loses the oldest chunks
            if chunks.full():
                chunks.get_nowait()
            chunks.put_nowait(item)

        def send(item) -> None:
            try:
                loop.call_soon_threadsafe(put, item)
            except RuntimeError:  # the loop has closed under us: nothing left to tell
                halt.set()

        def reader() -> None:
            while not halt.is_set():
                try:
                    with serial.Serial(config["port"], int(config.get("baudrate", 115200)),
                                       timeout=0.1) as port:
                        send("connected")
                        while not halt.is_set():
                            data = port.read(max(1, port.in_waiting))
                            if data:
                                send((data, clock()))
                except (serial.SerialException, OSError):
                    pass
                else:
                    return
                send("disconnected")
                halt.wait(float(config.get("reconnect_s", 0.5)))

        thread = threading.Thread(target=reader, name=f"serial {config['port']}", daemon=True)
        thread.start()
        if "on_ready" in config:
            config["on_ready"](config["port"])
        stopper = asyncio.ensure_future(stop.wait())
        connected = False
        try:
            while not stop.is_set():
                getter = asyncio.ensure_future(chunks.get())
                await asyncio.wait({getter, stopper}, return_when=asyncio.FIRST_COMPLETED)
                if not getter.done():
                    getter.cancel()
                    break
                item = getter.result()
                if isinstance(item, str):  # state change: a new connection starts clean
                    if (item == "connected") != connected:
                        connected = item == "connected"
                        if hasattr(parser, "reset"):  # forget a partial line or frame
                            parser.reset()
                        notify(item)
                    continue
                samples = parser.feed(*item)
                if samples:
                    on_samples(samples)
        finally:
            halt.set()
            stopper.cancel()
            await asyncio.to_thread(thread.join, 1.0)

    run.__doc__ = f"Serial input ({parser_cls.__name__}); config: port, baudrate."
    return run
