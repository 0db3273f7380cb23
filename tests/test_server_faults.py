"""Faults over real sockets: a site drops out and returns, hostile and broken clients, a
slow client, connect/disconnect churn without memory growth, garbage input; and never a
NaN or non-unit quaternion on the wire.

``python tests/test_server_faults.py [N]`` runs N (default 1000) connect/disconnect cycles
and prints the memory growth."""

from __future__ import annotations

import asyncio
import contextlib
import gc
import socket
import sys
import tracemalloc

import msgpack
import numpy as np
import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed, InvalidStatus

from fip_bridge.outputs import pose as P
from fip_bridge.outputs import protocol as proto
from fip_bridge.sensors.wire import fipudp
from server_fixtures import (SITES, Server, Socat, WsClient, config, load_stream, make_checkpoint,
                             motion, needs_socat, until)


def check_wire(frames: list[dict]) -> None:
    q = np.asarray([f["rotations"] for f in frames], np.float64).reshape(-1, 24, 4)
    assert np.isfinite(q).all() and np.abs(np.linalg.norm(q, axis=-1) - 1).max() < 1e-5


class Sender:
    """Sends the project's UDP packets for performer 0 at 60 Hz in the background."""

    def __init__(self, addr):
        self.addr, self.k, self.sites = addr, 0, set(range(6))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    async def run(self, frames: int):
        for _ in range(frames):
            sensors = [(i, *motion(self.k, i), self.k * 16667) for i in sorted(self.sites)]
            self.sock.sendto(fipudp.encode_packet(self.k, 0, sensors), self.addr)
            self.k += 1
            await asyncio.sleep(1 / 60)


@contextlib.asynccontextmanager
async def serving(ckpt, send: int = 0, **kw):
    """A server with one UDP input and a ``Sender`` into it, stopped on the way out; with
    ``send``, that many frames go on being sent in the background meanwhile."""
    server = Server(config(inputs=[{"type": "udp", "name": "udp", "port": 0}], **kw),
                    load_stream(str(ckpt)))
    await server.start()
    sending = None
    try:
        await until(lambda: "udp" in server.input_addrs)
        tx = Sender(server.input_addrs["udp"])
        if send:
            sending = asyncio.create_task(tx.run(send))
        yield server, tx
    finally:
        if sending is not None:
            sending.cancel()
        await server.stop()


@pytest.mark.slow
def test_site_drops_out_and_returns(ckpt):
    async def main():
        async with serving(ckpt) as (server, tx), WsClient(server.port) as c:
            await tx.run(20)
            tx.sites.discard(4)         # the head sensor goes silent...
            await tx.run(25)
            tx.sites.add(4)             # ...and comes back
            await tx.run(3)
            returned = len(c.frames(0))
            await tx.run(20)
            ended = len(c.frames(0))    # before the end of sending itself goes stale
        return c.frames(0), returned, ended
    frames, returned, ended = asyncio.run(main())
    deg = [bool(f["flags"] & P.DEGRADED) for f in frames]
    first = deg.index(True)
    # (loose counts: a loaded machine steps less often, the order of events is what matters)
    assert not any(deg[:first]) and first >= 3
    assert sum(deg[first:returned]) >= 3
    assert ended - returned >= 3 and not any(deg[returned:ended])   # cleared by itself
    check_wire(frames)


def test_hostile_clients_do_not_disturb_the_server(ckpt):
    async def main():
        async with serving(ckpt, send=10_000, token="letmein") as (server, tx):
            with pytest.raises(InvalidStatus) as e:  # no token: refused at the handshake
                await connect(f"ws://127.0.0.1:{server.port}/ws")
            assert e.value.response.status_code == 401
            async with WsClient(server.port, "/ws?token=letmein") as good:
                # a client that leaves in the middle of a frame it is sending
                r, w = await asyncio.open_connection("127.0.0.1", server.port)
                w.write(b"GET /ws?token=letmein HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\n"
                        b"Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                        b"Sec-WebSocket-Version: 13\r\n\r\n")
                await r.readuntil(b"\r\n\r\n")
                w.write(b"\x82\xfe\x10\x00\x01\x02\x03\x04" + b"half a message")
                await w.drain()
                w.close()
                # oversized, text and malformed messages
                async with connect(f"ws://127.0.0.1:{server.port}/ws?token=letmein",
                                   max_size=1 << 20) as bad:
                    await bad.recv()
                    await bad.send("text frames are refused")
                    await bad.send(b"\xc1")
                    await bad.send(proto.encode_client(proto.Calibrate(99, id=5)))
                    replies = [msgpack.unpackb(await bad.recv()) for _ in range(3)]
                    errors = [m for m in replies if m["type"] == "error"]
                    while len(errors) < 3:
                        m = msgpack.unpackb(await bad.recv())
                        if m["type"] == "error":
                            errors.append(m)
                    assert [m["code"] for m in errors] == ["bad_message", "bad_message",
                                                           "unknown_performer"]
                    assert errors[-1]["id"] == 5
                    await bad.send(b"\x80" * (proto.MAX_CLIENT_MESSAGE + 1))
                    with pytest.raises(ConnectionClosed) as closed:
                        while True:
                            await bad.recv()
                    assert closed.value.rcvd.code == 1009
                before = len(good.frames())
                await until(lambda: len(good.frames()) > before + 20)
                # the viewer is served on the same port
                r, w = await asyncio.open_connection("127.0.0.1", server.port)
                w.write(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n")
                head = await r.readuntil(b"\r\n\r\n")
                w.close()
                assert head.startswith(b"HTTP/1.1 200") and b"text/html" in head
        return good.frames()
    check_wire(asyncio.run(main()))


@pytest.mark.slow
def test_a_slow_client_does_not_delay_the_others(ckpt):
    async def main():
        async with serving(ckpt, send=10_000, queue=8) as (server, tx):
            # a client that reads nothing, with a tiny receive window
            raw = socket.socket()
            raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
            raw.connect(("127.0.0.1", server.port))
            raw.sendall(b"GET /ws HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                        b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n")
            await until(lambda: len(server.clients) == 1)
            slow = next(iter(server.clients))
            slow.positions = True  # bigger frames: its buffers fill sooner
            # a small kernel send buffer on the server's side of it (no autotuning to MBs)
            slow.ws.transport.get_extra_info("socket").setsockopt(
                socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
            async with WsClient(server.port) as fast:
                start = server.stats["steps"]
                await until(lambda: slow.dropped > 20, 30)
                await until(lambda: server.stats["steps"] > start + 60, 30)
                seqs = [f["seq"] for f in fast.frames()]
            raw.close()
        return seqs, slow
    seqs, slow = asyncio.run(main())
    assert len(slow.queue) <= 8
    # the reading client lost nothing: consecutive frames, none skipped
    assert len(seqs) > 50 and seqs == list(range(seqs[0], seqs[0] + len(seqs)))


@pytest.mark.slow
@needs_socat
def test_serial_port_vanishes_and_comes_back(tmp_path, ckpt):
    import serial
    from fip_bridge.sensors.wire import serial_line
    socat = Socat(tmp_path)
    socat.start()
    status: list[str] = []

    async def write(frames: int, k0: int):
        with serial.Serial(socat.b) as w:
            for k in range(k0, k0 + frames):
                w.write(b"".join(serial_line.encode_line(SITES[i], *motion(k, i)) for i in range(6)))
                w.flush()
                await asyncio.sleep(1 / 60)

    async def main():
        inp = {"type": "serial", "name": "serial", "port": socat.a, "reconnect_s": 0.1,
               "on_status": status.append}
        server = Server(config(inputs=[inp]), load_stream(str(ckpt)))
        await server.start()
        try:
            async with WsClient(server.port) as c:
                await until(lambda: "connected" in status)
                await write(20, 0)
                socat.stop()                        # unplugged
                await until(lambda: "disconnected" in status)
                await asyncio.sleep(0.3)
                gone = len(c.frames(0))
                socat.start()                       # plugged back in
                await until(lambda: status.count("connected") >= 2, 15)
                await write(20, 20)
                back = len(c.frames(0))
        finally:
            await server.stop()
            socat.stop()
        return c.frames(0), gone, back
    frames, gone, back = asyncio.run(main())
    deg = [bool(f["flags"] & P.DEGRADED) for f in frames]
    assert any(deg[:gone]) and not deg[back - 1]   # stale while unplugged, live again after
    check_wire(frames)


async def churn(server: Server, n: int) -> None:
    url = f"ws://127.0.0.1:{server.port}/ws"
    for i in range(n):
        ws = await connect(url, compression=None)
        await ws.recv()  # hello
        if i % 3 == 0:
            await ws.send(proto.encode_client(proto.Subscribe(None, "model", status=False)))
        if i % 2:
            ws.transport.abort()   # vanish without a close handshake
        else:
            await ws.close()
    await until(lambda: not server.clients)


async def memory_growth(ckpt, cycles: int, warmup: int = 30) -> tuple[list[int], Server]:
    """Traced memory after ``warmup`` cycles, then after each of two halves of ``cycles``:
    caches warm up in the first half, a per-connection leak grows both."""
    async with serving(ckpt, send=100_000) as (server, tx):
        await churn(server, warmup)
        gc.collect()
        tracemalloc.start()
        marks = [tracemalloc.get_traced_memory()[0]]
        for _ in range(2):
            await churn(server, cycles // 2)
            await asyncio.sleep(0.1)
            gc.collect()  # closed connections hold reference cycles until a collection
            marks.append(tracemalloc.get_traced_memory()[0])
        tracemalloc.stop()
    return marks, server


@pytest.mark.slow
def test_connect_disconnect_cycles_do_not_grow_memory(ckpt):
    marks, server = asyncio.run(memory_growth(ckpt, 300))
    assert server.stats["clients_total"] == 330 and not server.clients
    second_half = marks[2] - marks[1]
    assert second_half < 48 * 1024, marks  # a leak of 0.3 KiB per connection would show


def test_garbage_and_nan_input_never_reaches_the_wire(ckpt):
    async def main():
        async with serving(ckpt) as (server, tx), WsClient(server.port) as c:
            await tx.run(10)
            s, addr = tx.sock, tx.addr
            nan = [(i, (float("nan"), 0.0, 0.0, 1.0), (0.0, float("inf"), 0.0), 0) for i in range(6)]
            for k in range(30):
                s.sendto(fipudp.encode_packet(1000 + 2 * k, 0, nan), addr)
                s.sendto(bytes(np.random.default_rng(k).integers(0, 256, 40, dtype=np.uint8)), addr)
                s.sendto(fipudp.encode_packet(1001 + 2 * k, 0, [(0, (5.0, 0.0, 0.0, 0.0), (0, 0, 0), 0)]), addr)
                await asyncio.sleep(1 / 120)
            await tx.run(10)
            await asyncio.sleep(0.1)
        return c.frames(), server
    frames, server = asyncio.run(main())
    stats = server.parsers["udp"][0].stats
    assert stats["malformed"] >= 60 and len(frames) > 15
    check_wire(frames)


if __name__ == "__main__":
    import tempfile
    from pathlib import Path
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 1000
    ck = make_checkpoint(Path(tempfile.mkdtemp()) / "random.pt")
    marks, server = asyncio.run(memory_growth(ck, n))
    print(f"{n} connect/disconnect cycles (after 30 warm-up): traced memory "
          f"+{(marks[1] - marks[0]) / 1024:.1f} KiB over the first {n // 2}, "
          f"+{(marks[2] - marks[1]) / 1024:.1f} KiB over the last {n // 2}; "
          f"clients total {server.stats['clients_total']}, open {len(server.clients)}")
