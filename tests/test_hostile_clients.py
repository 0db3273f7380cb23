"""Hostile WebSocket clients and web pages (issue 12, findings 2 and 3), over real sockets:
the Origin policy, per-client message budgets, bounded queues for every message kind and
the disconnect of clients that never read. The live numbers (frame rate next to a flood,
hello latency, RSS with never-reading clients) come from ``tests/hostile_bench.py``."""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket

import msgpack
import pytest
from websockets.asyncio.client import connect
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed, InvalidStatus

from fip_bridge.outputs import protocol as proto
from fip_bridge.sensors.wire import fipudp
from fip_bridge.server import clients as C
from server_fixtures import SITES, Server, WsClient, config, load_stream, motion, until

HANDSHAKE = (b"GET /ws HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
             b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n")


async def _send(addr, frames: int):
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for k in range(frames):
            sensors = [(i, *motion(k, i), k * 16667) for i in range(len(SITES))]
            sock.sendto(fipudp.encode_packet(k, 0, sensors), addr)
            await asyncio.sleep(1 / 60)
    finally:
        sock.close()


@contextlib.asynccontextmanager
async def serving(ckpt, **kw):
    """A server with a UDP input fed at 60 Hz for as long as the block runs."""
    server = Server(config(inputs=[{"type": "udp", "name": "udp", "port": 0}], **kw),
                    load_stream(str(ckpt)))
    await server.start()
    task = None
    try:
        await until(lambda: "udp" in server.input_addrs)
        task = asyncio.create_task(_send(server.input_addrs["udp"], 100_000))
        yield server
    finally:
        if task is not None:
            task.cancel()
        await server.stop()


def raw_never_reading(port: int) -> socket.socket:
    """A WebSocket handshake, then nothing read, with a tiny receive window."""
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
    s.connect(("127.0.0.1", port))
    s.sendall(HANDSHAKE)
    return s


# -- queues and budgets, as objects ---------------------------------------------------------

def test_every_message_kind_is_bounded_in_a_client_queue():
    """Finding 3: non-frame messages were never dropped, so a client that never read grew
    without bound (10k broadcasts, 20 clients: +148 MB)."""
    c = C.Client(None, 8)
    c.put(b"hello", key="hello")
    for k in range(10_000):
        c.put(b"frame%d" % k, frame=True)
        c.put(b"performers%d" % k, key="performers")
        c.put(b"status%d" % k, key=("status", k % 3))
        c.put(b"ack%d" % k)
    kinds = [e[0] for e in c.queue]
    assert kinds.count("f") == 8 and kinds.count("r") == C.MAX_REPLIES and kinds.count("k") == 5
    msgs = [e[2] for e in c.queue]
    assert msgs[0] == b"hello" and b"performers9999" in msgs and b"status9999" in msgs
    assert msgs[-1] == b"ack9999" and b"frame9999" in msgs and b"frame9991" not in msgs
    assert c.dropped == 10_000 - 8


def test_budget_refills_at_its_rate():
    b = C.Budget(rate=10.0, burst=5.0)
    assert all(b.take(1, 0.0) for _ in range(5)) and not b.take(1, 0.0)
    assert b.take(1, 0.1) and not b.take(1, 0.1)
    assert all(b.take(1, 10.0) for _ in range(5)) and not b.take(1, 10.0)  # capped at burst


@pytest.mark.parametrize("origin, host, ok", [
    (None, "127.0.0.1:8765", True),                           # Unity, Python, native
    ("http://127.0.0.1:8765", "127.0.0.1:8765", True),        # the viewer, as served
    ("http://localhost:8765", "localhost:8765", True),
    ("http://192.168.1.5:8765", "192.168.1.5:8765", True),    # the viewer over the LAN
    ("https://evil.example", "127.0.0.1:8765", False),
    ("http://evil.example:8765", "evil.example:8765", False),  # DNS rebinding
    ("http://127.0.0.1:9999", "127.0.0.1:8765", False),       # another local server's page
    ("null", "127.0.0.1:8765", False),                        # sandboxed frames, file://
    ("https://show.example", "127.0.0.1:8765", True),         # listed
])
def test_origin_policy(origin, host, ok):
    h = Headers([("Host", host)] + ([("Origin", origin)] if origin else []))
    assert C.origin_allowed(h, "0.0.0.0", 8765, ["https://show.example"]) is ok


# -- live ---------------------------------------------------------------------------------

@pytest.mark.slow
def test_a_foreign_origin_is_refused_and_cannot_drive_the_server(ckpt, tmp_path):
    """Finding 2: a page on https://evil.example got 101, frames, and its commands obeyed
    (a calibration file written)."""
    cal = tmp_path / "cal"

    async def main():
        async with serving(ckpt, calibration_dir=str(cal),
                           allow_origins=["https://show.example"]) as server:
            url = f"ws://127.0.0.1:{server.port}/ws"
            for evil in ("https://evil.example", f"http://evil.example:{server.port}", "null"):
                with pytest.raises(InvalidStatus) as e:
                    async with connect(url, origin=evil) as ws:
                        await ws.send(proto.encode_client(proto.Calibrate(0, countdown_s=0, hold_s=0.5)))
                assert e.value.response.status_code == 403
            assert server.stats["refused_origin"] == 3 and not server.clients
            for good in (None, f"http://127.0.0.1:{server.port}", "https://show.example"):
                async with connect(url, origin=good) as ws:
                    assert msgpack.unpackb(await ws.recv())["type"] == "hello"
            await asyncio.sleep(1.0)
        return server
    server = asyncio.run(main())
    assert server.stats["clients_total"] == 3
    assert not cal.exists() or not list(cal.iterdir())  # no command was obeyed


@pytest.mark.slow
def test_a_flooding_client_is_closed_and_the_others_keep_their_frames(ckpt):
    """Finding 3: a client sending 1-byte invalid messages made new connections time out for
    21 s and another client get 2 frames in 23 s; now it gets one error and a 1008 close."""
    async def main():
        async with serving(ckpt) as server, WsClient(server.port) as good:
            await until(lambda: len(good.frames()) > 5)
            errors = []
            async with connect(f"ws://127.0.0.1:{server.port}/ws", max_queue=None) as bad:
                with contextlib.suppress(ConnectionClosed):
                    for _ in range(100_000):
                        await bad.send(b"\xc1")
                with contextlib.suppress(ConnectionClosed):
                    async for m in bad:
                        errors.append(msgpack.unpackb(m).get("code"))
                code = bad.close_code
            before = len(good.frames())
            async with WsClient(server.port) as late:   # a new client gets its hello
                assert late.hello["type"] == "hello"
            await until(lambda: len(good.frames()) > before + 30, 10)
        return server, code, errors
    server, code, errors = asyncio.run(main())
    assert code == 1008 and server.stats["rate_limited"] == 1
    # closed within seconds: its burst, then a few seconds of its rate at most
    assert errors.count("rate_limited") <= 1
    assert server.stats["bad_messages"] <= C.MSG_BURST + 5 * C.MSG_RATE


def test_a_client_over_its_command_budget_is_closed(ckpt, monkeypatch):
    """State changes cost milliseconds each: a burst of 40 is fine, then 20 a second (here
    next to nothing, so the count does not depend on this machine's speed)."""
    monkeypatch.setattr(C, "COMMAND_RATE", 1e-6)

    async def main():
        async with serving(ckpt) as server, WsClient(server.port) as c:
            cmd = proto.SetMeasurements(0, (0, 1.8, 0.5, 0.85))
            with contextlib.suppress(ConnectionClosed):
                for _ in range(int(C.COMMAND_BURST) + 5):
                    await c.send(cmd)
            await until(lambda: c.ws.close_code is not None)
        return server, c
    server, c = asyncio.run(main())
    kinds = [m.get("code", m["type"]) for m in c.messages if m["type"] in ("ack", "error")]
    assert c.ws.close_code == 1008 and server.stats["rate_limited"] == 1
    assert kinds.count("ack") == C.COMMAND_BURST
    assert kinds[-1] == "rate_limited" and kinds.count("rate_limited") == 1


@pytest.mark.slow
def test_never_reading_clients_keep_bounded_queues_and_are_disconnected(ckpt, monkeypatch):
    """Finding 3: with 20 never-reading clients, every set_measurements grew every queue by
    one ``performers`` message, and clients that never read were never disconnected."""
    monkeypatch.setattr(C, "STALL_S", 60.0)   # first the queues, then the disconnect

    async def main():
        async with serving(ckpt, queue=8) as server:
            raws = [raw_never_reading(server.port) for _ in range(20)]
            await until(lambda: len(server.clients) == 20)
            for c in server.clients:   # small kernel buffers: writes block at once
                c.ws.transport.get_extra_info("socket").setsockopt(
                    socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
                c.positions = True
            watched = list(server.clients)
            senders = [await WsClient(server.port).__aenter__() for _ in range(5)]  # they read
            cmd = proto.SetMeasurements(0, (0, 1.8, 0.5, 0.85))
            for k in range(100):      # 500 commands, each a performers broadcast, in budget
                await asyncio.gather(*(s.send(cmd) for s in senders))
                if k >= 30:
                    await asyncio.sleep(1 / 18)
            await until(lambda: sum(m["type"] == "ack" for s in senders for m in s.messages) == 500, 30)
            longest = max(len(c.queue) for c in watched)
            coalesced = min(c.dropped_control for c in watched)
            monkeypatch.setattr(C, "STALL_S", 1.5)
            await until(lambda: not set(watched) & server.clients, 20)
            assert server.stats["stalled"] == 20 and len(server.clients) == 5
            for s in senders:
                await s.__aexit__(None, None, None)
            for r in raws:
                r.close()
            return server, longest, coalesced
    server, longest, coalesced = asyncio.run(main())
    assert longest <= 8 + C.MAX_REPLIES + 3, longest
    assert coalesced > 300         # the broadcasts happened, and each replaced the last
    assert server.stats["rate_limited"] == 0


def test_a_hostile_calibration_file_is_ignored_with_a_warning(ckpt, tmp_path, caplog):
    """Finding 6: a 100,000-deep calibration JSON raised RecursionError out of the loader."""
    cal = tmp_path / "cal"
    cal.mkdir()
    for depth, why in ((100_000, "larger than"), (20_000, "nested deeper")):
        (cal / "performer-0.json").write_text("[" * depth + "]" * depth)
        caplog.clear()
        server = Server(config(calibration_dir=str(cal)), load_stream(str(ckpt)))
        assert server.engine.infos()[0].calibrated is False
        assert any("ignoring" in r.getMessage() and why in r.getMessage() for r in caplog.records)


def test_the_viewer_connects_from_its_own_origin(ckpt):
    """The policy does not lock out the bundled viewer: its page's origin is the server's."""
    async def main():
        async with serving(ckpt) as server:
            r, w = await asyncio.open_connection("127.0.0.1", server.port)
            w.write(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
            head = await r.readuntil(b"\r\n\r\n")
            w.close()
            async with connect(f"ws://127.0.0.1:{server.port}/ws",
                               origin=f"http://127.0.0.1:{server.port}") as ws:
                hello = msgpack.unpackb(await ws.recv())
        return head, hello
    head, hello = asyncio.run(main())
    assert head.startswith(b"HTTP/1.1 200") and hello["type"] == "hello"
    json.dumps(hello, default=str)


def test_python_osc_warnings_go_through_the_rate_limited_log():
    """Finding 5: python-osc warns on the root logger, once per bad packet (698 lines from
    3,797 garbage datagrams); routed, they come out at most once per RateLog period."""
    import logging
    import struct

    from pythonosc.osc_bundle import OscBundle

    seen: list[logging.LogRecord] = []
    handler = logging.Handler()
    handler.emit = seen.append
    root = logging.getLogger()
    root.addHandler(handler)
    try:
        f = C.route_pythonosc_logs(C.RateLog(every=60.0))
        before = f.count
        garbage = b"#bundle\0" + bytes(8) + struct.pack(">i", 4) + b"abcd"
        for _ in range(1000):
            OscBundle(garbage)   # "Could not identify content type" each time
        logging.getLogger("fip_bridge.test").warning("our own lines still pass")
    finally:
        root.removeHandler(handler)
    ours = [r for r in seen if r.name == "fip_bridge.server"]
    assert f.count - before == 1000 and len(ours) <= 1
    assert not [r for r in seen if r.pathname.startswith(C._PYTHONOSC)]
    assert any(r.getMessage() == "our own lines still pass" for r in seen)
