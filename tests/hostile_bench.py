"""Issue 12's live numbers against a running ``fip-bridge serve`` (not a pytest file: timings
on a shared machine are reported, not asserted).

    python tests/hostile_bench.py [--checkpoint default] [--seconds 10] [--broadcasts 10000]

A sensor feeder (its own process) sends the project's UDP packets at 60 Hz. Then:

1. flood: a good client's frame rate over ``--seconds``, alone and next to three flooding
   processes (niced, see ``flooder``) (1-byte invalid messages as fast as possible, reconnecting whenever closed;
   64 KiB messages likewise; pings at 190/s, just inside the budget), and the time from
   connect to ``hello`` of a new client every 0.25 s meanwhile;
2. memory: 20 clients that never read (2 KiB receive windows; each one the server
   disconnects as stalled is replaced at once, so 20 are connected throughout), then
   ``--broadcasts`` ``set_measurements`` (each a ``performers`` broadcast to every client)
   from 20 senders inside their budgets (5/s each: the server applies at most 100 state
   changes a second); the server's RSS (``/proc/PID/status``) before, at its peak and after.

``--phase flood`` or ``memory`` runs one (the flood phase is the timing-sensitive one: run
it as ``bash /tmp/team/quiet.sh python tests/hostile_bench.py --phase flood`` on a shared
machine).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import multiprocessing as mp
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import msgpack
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

sys.path.insert(0, str(Path(__file__).parent))
from server_fixtures import motion  # noqa: E402

from fip_bridge.outputs import protocol as proto  # noqa: E402
from fip_bridge.sensors.wire import fipudp  # noqa: E402

HANDSHAKE = (b"GET /ws HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
             b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n")


def free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def feeder(port: int) -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    t0, k = time.monotonic(), 0
    while True:
        sensors = [(i, *motion(k, i), k * 16667) for i in range(6)]
        s.sendto(fipudp.encode_packet(k, 0, sensors), ("127.0.0.1", port))
        k += 1
        time.sleep(max(0.0, t0 + k / 60 - time.monotonic()))


def flooder(url: str, kind: str, closed) -> None:
    # niced: on a real network the attacker's CPU is not the server's; on this machine the
    # flooders' own Python loops would otherwise take the cores the server needs
    os.nice(19)

    async def main():
        msg = {"tiny": b"\xc1", "big": b"\xc1" * 65_000,
               "ping": proto.encode_client(proto.Ping(1))}[kind]
        while True:
            try:
                async with connect(url, max_queue=None, open_timeout=5) as ws:
                    while True:
                        await ws.send(msg)
                        if kind == "ping":
                            await asyncio.sleep(1 / 190)
            except (ConnectionClosed, OSError, asyncio.TimeoutError):
                closed.value += 1
                await asyncio.sleep(0.01)
    asyncio.run(main())


async def frame_rate(url: str, seconds: float, probe: bool) -> tuple[float, list[float]]:
    hellos: list[float] = []
    async with connect(url) as ws:
        await ws.recv()
        stop = time.monotonic() + seconds

        async def probes():
            while time.monotonic() < stop:
                t = time.monotonic()
                async with connect(url, open_timeout=10) as p:
                    await p.recv()
                hellos.append((time.monotonic() - t) * 1e3)
                await asyncio.sleep(0.25)
        task = asyncio.create_task(probes()) if probe else None
        n, t0 = 0, None
        while time.monotonic() < stop:
            m = msgpack.unpackb(await ws.recv())
            if m["type"] == "frame":
                t0 = t0 or time.monotonic()
                n += 1
        fps = (n - 1) / (time.monotonic() - t0)
        if task is not None:
            await task
    return fps, hellos


def never_reader(port: int) -> socket.socket:
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
    s.connect(("127.0.0.1", port))
    s.sendall(HANDSHAKE)
    s.setblocking(False)
    return s


def server_side_ports(ws_port: int) -> set[int]:
    """Remote ports of the server's established connections (``/proc/net/tcp``): a client
    the server aborted while its window was full may never see the reset itself."""
    out = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        f = line.split()
        if f[3] == "01" and int(f[1].split(":")[1], 16) == ws_port:
            out.add(int(f[2].split(":")[1], 16))
    return out


async def memory(url: str, port: int, pid: int, broadcasts: int) -> dict:
    raws = [never_reader(port) for _ in range(20)]
    replaced = 0
    await asyncio.sleep(2.0)
    before = rss_mb(pid)
    senders = []
    for _ in range(20):
        ws = await connect(url, ping_interval=None)  # a loaded machine may lag 20 s
        senders.append((ws, asyncio.create_task(_drain(ws))))
    cmd = proto.encode_client(proto.SetMeasurements(0, (0, 1.8, 0.5, 0.85)))
    peak, t0, rounds = before, time.monotonic(), broadcasts // len(senders)
    for k in range(rounds):                    # 20 senders x 5/s: the server's 100/s
        await asyncio.gather(*(ws.send(cmd) for ws, _ in senders))
        if k % 5 == 0:
            peak = max(peak, rss_mb(pid))
            held = server_side_ports(port)
            for i, r in enumerate(raws):       # keep 20 never-reading clients connected
                if r.getsockname()[1] not in held:
                    r.close()
                    raws[i] = never_reader(port)
                    replaced += 1
        await asyncio.sleep(max(0.0, t0 + (k + 1) / 5.0 - time.monotonic()))
    sent_s = time.monotonic() - t0
    await asyncio.sleep(1.0)
    peak = max(peak, rss_mb(pid))
    after = rss_mb(pid)
    for ws, t in senders:
        t.cancel()
        await ws.close()
    for r in raws:
        r.close()
    return {"before": before, "peak": peak, "after": after, "seconds": sent_s,
            "broadcasts": rounds * len(senders), "replaced": replaced}


async def _drain(ws) -> None:
    with contextlib.suppress(ConnectionClosed):
        async for _ in ws:
            pass


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default="default")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--broadcasts", type=int, default=10_000)
    ap.add_argument("--phase", choices=["all", "flood", "memory"], default="all")
    args = ap.parse_args()
    ws_port, udp_port = free_port(), free_port(socket.SOCK_DGRAM)
    tmp = Path(tempfile.mkdtemp())
    (tmp / "s.toml").write_text(f'[server]\nport = {ws_port}\ncalibration_dir = ""\n\n'
                                f'[[input]]\ntype = "udp"\nport = {udp_port}\n')
    srv = subprocess.Popen([sys.executable, "-m", "fip_bridge.cli", "serve", "--config",
                            str(tmp / "s.toml"), "--checkpoint", args.checkpoint],
                           stdout=subprocess.PIPE, stderr=open(tmp / "err.log", "w"), text=True)
    procs = []
    try:
        while not srv.stdout.readline().startswith("Ctrl-C"):
            assert srv.poll() is None, (tmp / "err.log").read_text()
        procs.append(mp.Process(target=feeder, args=(udp_port,), daemon=True))
        procs[-1].start()
        url = f"ws://127.0.0.1:{ws_port}/ws"
        time.sleep(2.0)
        if args.phase in ("all", "flood"):
            flood(url, args.seconds, procs)
        if args.phase in ("all", "memory"):
            m = asyncio.run(memory(url, ws_port, srv.pid, args.broadcasts))
            print(f"RSS with 20 never-reading clients through {m['broadcasts']} broadcasts "
                  f"({m['seconds']:.1f} s; {m['replaced']} stalled ones disconnected by the server "
                  f"and replaced): before {m['before']:.1f} MB, peak {m['peak']:.1f} MB "
                  f"(+{m['peak'] - m['before']:.1f}), after {m['after']:.1f} MB "
                  f"(+{m['after'] - m['before']:.1f})")
        log = (tmp / "err.log").read_text().splitlines()
        print(f"server log: {len(log)} lines; last: {log[-1] if log else ''}")
    finally:
        for p in procs:
            p.terminate()
        srv.terminate()
        srv.wait(15)
    return 0


def flood(url: str, seconds: float, procs: list) -> None:
    alone, _ = asyncio.run(frame_rate(url, seconds, probe=False))
    probed, quiet_hellos = asyncio.run(frame_rate(url, 5.0, probe=True))
    closed = mp.Value("i", 0)
    for kind in ("tiny", "big", "ping"):
        procs.append(mp.Process(target=flooder, args=(url, kind, closed), daemon=True))
        procs[-1].start()
    time.sleep(1.0)
    flooded, hellos = asyncio.run(frame_rate(url, seconds, probe=True))
    for p in procs[1:]:
        p.terminate()
    del procs[1:]
    hs = sorted(hellos)
    print(f"frame rate of a good client: alone {alone:.1f} fps; with a new client every "
          f"0.25 s {probed:.1f} fps; with those and 3 flooders "
          f"{flooded:.1f} fps ({closed.value} flooding connections closed by the server)")
    print(f"connect -> hello of a new client: quiet median {statistics.median(quiet_hellos):.1f} ms; "
          f"flooded median {statistics.median(hs):.1f} ms, p90 {hs[int(0.9 * (len(hs) - 1))]:.1f} "
          f"ms, max {hs[-1]:.1f} ms over {len(hs)} connects")


if __name__ == "__main__":
    sys.exit(main())
