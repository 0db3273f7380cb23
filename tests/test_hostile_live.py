"""Issue 12 end to end: a ``fip-bridge serve`` process from a TOML file as the README shows,
an OSC sender at 60 Hz, then the probe's 20-byte datagram and thousands of garbage
datagrams (findings 1 and 5), a foreign-Origin page (finding 2) and the token kept off the
endpoint lines (finding 6). Frames must keep flowing, the log stay short, Ctrl-C work."""

from __future__ import annotations

import asyncio
import os
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import InvalidStatus

from fip_bridge.sensors.wire import fipudp, osc
from live_fixtures import free_port, interrupt
from server_fixtures import SITES, motion

pytestmark = pytest.mark.slow   # every test here starts a server process

HOSTILE = b"#bundle\0" + bytes(8) + struct.pack(">i", -4)
# python-osc logs "Could not identify content type" on the root logger for each of these
GARBAGE = b"#bundle\0" + bytes(8) + struct.pack(">i", 4) + b"abcd"
TOKEN = "hunter2-not-for-logs"


def start_server(tmp_path, ckpt, toml: str):
    cfg = tmp_path / "server.toml"
    cfg.write_text(toml)
    err = open(tmp_path / "stderr.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "fip_bridge.cli", "serve", "--config", str(cfg),
                             "--checkpoint", str(ckpt), "--runner", "fast", "--seconds", "120"],
                            stdout=subprocess.PIPE, stderr=err, text=True)
    lines = []
    end = time.monotonic() + 90
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if line.startswith("Ctrl-C to stop"):
            return proc, lines
    proc.kill()
    raise AssertionError(f"server did not start: {lines} {(tmp_path / 'stderr.log').read_text()[-2000:]}")


def test_osc_datagram_garbage_and_foreign_pages_against_a_running_server(tmp_path, ckpt):
    ws_port, osc_port = free_port(), free_port(socket.SOCK_DGRAM)
    proc, lines = start_server(tmp_path, ckpt, f"""
[server]
port = {ws_port}
token = "{TOKEN}"
calibration_dir = ""

[[input]]
type = "osc"
port = {osc_port}
""")
    try:
        out = "".join(lines)
        assert TOKEN not in out and f"ws://127.0.0.1:{ws_port}/ws?token=<hidden>" in out
        result = asyncio.run(_drive(ws_port, osc_port))
    finally:
        rc = interrupt(proc)
    before, after, refused = result
    assert before >= 30 and after >= 60, result       # ~120 expected in the 2 s after
    assert refused == [403, 403] and rc in (0, 130)
    log = (tmp_path / "stderr.log").read_text()
    assert "Traceback" not in log and TOKEN not in log
    assert len(log.splitlines()) < 30, log[-3000:]     # python-osc alone wrote one per datagram
    assert "malformed packets so far" in log


async def _drive(ws_port: int, osc_port: int):
    url = f"ws://127.0.0.1:{ws_port}/ws?token={TOKEN}"
    frames: list[float] = []
    stop = asyncio.Event()

    async def send():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            k = 0
            while not stop.is_set():
                s.sendto(osc.encode_bundle("0", [(SITES[i], *motion(k, i)) for i in range(6)]),
                         ("127.0.0.1", osc_port))
                k += 1
                await asyncio.sleep(1 / 60)

    async def read(ws):
        async for m in ws:
            if msgpack.unpackb(m)["type"] == "frame":
                frames.append(time.monotonic())

    sender = asyncio.create_task(send())
    async with connect(url) as ws:
        reader = asyncio.create_task(read(ws))
        await asyncio.sleep(1.5)
        before = len(frames)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(HOSTILE, ("127.0.0.1", osc_port))
            for k in range(3797):
                s.sendto(GARBAGE, ("127.0.0.1", osc_port))
                if k % 100 == 0:
                    await asyncio.sleep(0)
        t_attack = time.monotonic()
        await asyncio.sleep(2.5)
        after = sum(1 for t in frames if t > t_attack + 0.5)
        refused = []
        for origin in ("https://evil.example", f"http://evil.example:{ws_port}"):
            try:
                async with connect(url, origin=origin):
                    refused.append(101)
            except InvalidStatus as e:
                refused.append(e.response.status_code)
        reader.cancel()
    stop.set()
    await asyncio.gather(sender, return_exceptions=True)
    return before, after, refused



@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc/net/udp is Linux's")
def test_a_flood_the_server_cannot_keep_up_with_is_counted_and_logged(tmp_path, ckpt):
    """Datagrams faster than the server reads them, into a small ``recv_buffer`` from the
    TOML: the kernel drops some, and the log says how many (the server fell behind its
    sensors) instead of the samples vanishing unseen; the server stays up."""
    ws_port, udp_port, n = free_port(), free_port(socket.SOCK_DGRAM), 30000
    over_cap = 4 * int(Path("/proc/sys/net/core/rmem_max").read_text())   # a second input asks this
    proc, _ = start_server(tmp_path, ckpt, f"""
[server]
port = {ws_port}
calibration_dir = ""

[[input]]
type = "udp"
port = {udp_port}
recv_buffer = 65536

[[input]]
type = "udp"
name = "big"
port = {free_port(socket.SOCK_DGRAM)}
recv_buffer = {min(over_cap, 1 << 28)}
""")
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for seq in range(n):
                s.sendto(fipudp.encode_packet(seq, 0, [(k, *motion(seq, k), seq * 16667)
                                                       for k in range(6)]), ("127.0.0.1", udp_port))
        log, end = "", time.monotonic() + 15   # the status loop reports once a second
        while "the kernel dropped" not in log and time.monotonic() < end:
            time.sleep(0.2)
            log = (tmp_path / "stderr.log").read_text()
        assert proc.poll() is None, log[-2000:]
    finally:
        rc = interrupt(proc)
    log = (tmp_path / "stderr.log").read_text()   # whole, now that the server has stopped
    lost = [int(w) for line in log.splitlines() if "the kernel dropped" in line
            for w in [line.split("the kernel dropped ")[1].split()[0]]]
    assert lost and 0 < lost[-1] < n, log[-2000:]
    assert "receive buffer 128 KiB" in log and "Traceback" not in log and rc in (0, 130)
    if over_cap <= 1 << 28:   # the kernel's cap is below what "big" asked: said once, with the fix
        assert log.count("input big: the kernel granted") == 1 and "net.core.rmem_max=" in log


if __name__ == "__main__":
    sys.exit(pytest.main([os.path.abspath(__file__), "-q", "-p", "no:cacheprovider"]))
