"""Shared pieces of the server tests: a random-weight FIP checkpoint (the real architecture),
a server on 127.0.0.1 with free ports, a WebSocket client, sensor motion to send, and the
comparison of what a client received with an offline run of the engine (the wait and the
socat pty pair come from live_fixtures, shared with the sensor tests)."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import msgpack
import numpy as np
import torch
from websockets.asyncio.client import connect

from fip_bridge.model import FIP, save_checkpoint
from fip_bridge.outputs import protocol as proto
from fip_bridge.server.app import Server
from fip_bridge.server.frame_graph import load_stream as _load_stream
from fip_bridge.server.config import ServerConfig
from fip_bridge.server.offline import offline_engine, run_offline
from live_fixtures import Socat, needs_socat, until

SITES = ("left_forearm", "right_forearm", "left_shank", "right_shank", "head", "pelvis")


def load_stream(checkpoint: str, runner: str = "fast"):
    """The tests' runner: fast torch (ONNX Runtime's in-memory export costs ~2 s a server)."""
    return _load_stream(checkpoint, runner)


def make_checkpoint(path: Path) -> Path:
    torch.manual_seed(0)
    save_checkpoint(path, FIP().eval(), {"note": "random weights, for tests"})
    return path


def motion(frame: int, site: int) -> tuple[tuple, tuple]:
    """A smooth, plausible (w, x, y, z) and acceleration for one site at one frame."""
    t = frame / 60.0
    ang = 0.4 * math.sin(2 * math.pi * 0.8 * t + site)
    ax = np.array([math.sin(site + 1), math.cos(site + 2), 0.5])
    ax /= np.linalg.norm(ax)
    q = (math.cos(ang / 2), *(math.sin(ang / 2) * ax))
    a = (0.8 * math.sin(3 * t + site), 0.3 * math.cos(2 * t), 0.2 * site * math.sin(t))
    return tuple(float(v) for v in q), a


class WsClient:
    """Connects, reads the hello, then collects every message in the background."""

    def __init__(self, port: int, path: str = "/ws"):
        self.url = f"ws://127.0.0.1:{port}{path}"
        self.messages: list[dict] = []

    async def __aenter__(self):
        self.ws = await connect(self.url, max_size=1 << 20, compression=None)
        self.hello = msgpack.unpackb(await self.ws.recv())
        self.task = asyncio.create_task(self._read())
        return self

    async def _read(self):
        try:
            async for m in self.ws:
                self.messages.append(msgpack.unpackb(m))
        except Exception:
            pass

    async def send(self, cmd) -> None:
        await self.ws.send(proto.encode_client(cmd))

    def frames(self, performer: int | None = None) -> list[dict]:
        return [m for m in self.messages if m["type"] == "frame"
                and (performer is None or m["performer"] == performer)]

    async def __aexit__(self, *exc):
        await self.ws.close()
        self.task.cancel()
        await asyncio.gather(self.task, return_exceptions=True)


def config(**kw) -> ServerConfig:
    kw.setdefault("port", 0)
    kw.setdefault("calibration_dir", "")
    return ServerConfig(**kw)


def offline_poses(recording: Path, cfg: ServerConfig, checkpoint: Path, runner: str = "fast") -> list:
    """The engine rebuilt from the recording alone, fed its samples, commands and ticks."""
    engine = offline_engine(recording, load_stream(str(checkpoint), runner))
    assert [p.cfg.sites for p in engine.performers] == [p.sites for p in cfg.performers]
    return run_offline(recording, engine)


def assert_frames_equal(received: list[dict], poses: list, convention: str = "unity") -> None:
    """Every frame a client got equals the offline engine's pose of the same performer and
    seq (rotations, root, flags, t_us; not latency, which is wall time)."""
    assert received, "no frames received"
    offline = {(p.performer, p.seq): proto.frame_message(p, convention) for p in poses}
    for m in received:
        want = offline[(m["performer"], m["seq"])]
        for k in ("rotations", "root_position", "flags", "t_us"):
            got, exp = m[k], want[k]
            if k == "rotations":  # both are float32 on the wire: compare as float32
                got, exp = np.float32(got), np.float32(exp)
                assert np.array_equal(got, exp), (m["seq"], np.abs(got - exp).max())
            else:
                assert got == exp, (k, m["seq"], got, exp)
    quats = np.asarray([m["rotations"] for m in received], np.float64).reshape(-1, 24, 4)
    assert np.isfinite(quats).all()
    assert np.abs(np.linalg.norm(quats, axis=-1) - 1).max() < 1e-5


__all__ = ["Server", "WsClient", "config", "make_checkpoint", "motion", "until", "offline_poses",
           "assert_frames_equal", "Socat", "needs_socat", "SITES", "load_stream"]
