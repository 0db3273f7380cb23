"""The README's live-use commands, copied verbatim from README.md, run as a user would: the
`fip-bridge` process with the shipped model, its real device stand-in in another process
(the example UDP sender; six emulated SlimeVR trackers; a socat pty at /dev/ttyUSB0 fed by
the example serial sender), a WebSocket client counting frames, and independent OSC
receivers for VMC and VRChat. Network sensor inputs are kept on 127.0.0.1 by
``FIP_BRIDGE_SENSOR_HOST`` (the command's default is every interface)."""

from __future__ import annotations

import os
import re
import shlex
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
from pythonosc.osc_bundle import OscBundle
from pythonosc.osc_message import OscMessage
from websockets.sync.client import connect

from live_fixtures import interrupt

pytestmark = pytest.mark.slow   # every test here starts a server process

ROOT = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent


def readme_commands() -> list[str]:
    """The command lines of the README's "Live use" block."""
    text = (ROOT / "README.md").read_text()
    block = text.split("## Live use", 1)[1].split("```sh", 1)[1].split("```", 1)[0]
    return [ln.strip() for ln in block.splitlines() if ln.strip() and not ln.startswith("#")]


def command(prefix: str) -> list[str]:
    lines = [c for c in readme_commands() if c.startswith(prefix)]
    assert len(lines) == 1, (prefix, readme_commands())
    argv = shlex.split(lines[0])
    if argv[0] == "python":   # the README's "python" is this interpreter
        argv[0] = sys.executable
    return argv


def env(tmp: Path) -> dict:
    return {**os.environ, "HOME": str(tmp), "FIP_BRIDGE_SENSOR_HOST": "127.0.0.1",
            "PYTHONUNBUFFERED": "1"}


def port_free(port: int, kind=socket.SOCK_STREAM) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        if kind == socket.SOCK_STREAM:   # as asyncio's servers do: TIME_WAIT is no obstacle
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
            return True
        except OSError:
            return False


class Served:
    """``fip-bridge serve ...`` as a process; ready once it printed its startup lines."""

    def __init__(self, argv: list[str], tmp: Path, cwd: Path):
        for p in (8765,):
            if not port_free(p):
                pytest.skip(f"port {p} is taken on this machine (the README's command uses it)")
        self.out, self.err = tmp / "stdout.txt", tmp / "stderr.txt"
        self.proc = subprocess.Popen(argv, cwd=cwd, env=env(tmp), stdout=open(self.out, "w"),
                                     stderr=open(self.err, "w"))
        end = time.monotonic() + 180
        while "Ctrl-C to stop" not in self.stdout():
            assert self.proc.poll() is None, self.stderr()[-3000:]
            assert time.monotonic() < end, "the server never printed its startup lines"
            time.sleep(0.1)

    def stdout(self) -> str:
        return self.out.read_text()

    def stderr(self) -> str:
        return self.err.read_text()

    def stop(self) -> int:
        return self.proc.returncode if self.proc.poll() is not None else interrupt(self.proc)


def collect(seconds: float, until=None) -> list[dict]:
    """WebSocket messages for ``seconds`` (or until ``until(messages)``)."""
    msgs = []
    with connect("ws://127.0.0.1:8765/ws", max_size=1 << 20) as ws:
        end = time.monotonic() + seconds
        while time.monotonic() < end and not (until and until(msgs)):
            try:
                msgs.append(msgpack.unpackb(ws.recv(timeout=0.5)))
            except TimeoutError:
                pass
    return msgs


def frames_of(msgs, performer=0) -> list[dict]:
    return [m for m in msgs if m["type"] == "frame" and m["performer"] == performer]


def assert_streaming(frames: list[dict], at_least: int) -> None:
    assert len(frames) >= at_least, f"{len(frames)} frames"
    q = np.asarray([f["rotations"] for f in frames], np.float64).reshape(-1, 24, 4)
    assert np.isfinite(q).all() and np.abs(np.linalg.norm(q, axis=-1) - 1).max() < 1e-4
    assert np.ptp(q, axis=0).max() > 1e-3, "the pose never moved"


class OscReceiver:
    """A plain UDP socket on 127.0.0.1:port; datagrams parsed by python-osc."""

    def __init__(self, port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)

    def messages(self, seconds: float = 1.0) -> list[tuple[str, tuple]]:
        """What arrived, read for at most ``seconds`` (the sender never pauses)."""
        out, end = [], time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data = self.sock.recv(4096)
            except (TimeoutError, socket.timeout):
                break
            if OscBundle.dgram_is_bundle(data):
                out += [(m.address, tuple(m.params)) for m in OscBundle(data)
                        if isinstance(m, OscMessage)]
            else:
                m = OscMessage(data)
                out.append((m.address, tuple(m.params)))
        return out


def test_readme_udp_command_with_the_example_sender_calibrates_and_streams(tmp_path):
    server = Served(command("fip-bridge serve --input udp"), tmp_path, tmp_path)
    sender = subprocess.Popen(command("python examples/send_udp.py"), cwd=ROOT, env=env(tmp_path),
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        msgs = collect(20, lambda m: len(frames_of(m)) >= 400
                       and any(x["type"] == "calibration" and x["state"] in ("done", "failed")
                               for x in m))
    finally:
        sender.terminate()
        sender.wait(10)
        code = server.stop()
    cal = [m for m in msgs if m["type"] == "calibration"]
    assert cal and cal[-1]["state"] == "done", cal
    err = server.stderr()
    assert "performer 0: calibrated" in err and "Traceback" not in err, err[-3000:]
    assert "input udp: fip-bridge UDP packet" in server.stdout()
    assert "udp 127.0.0.1:9770" in server.stdout()
    assert_streaming(frames_of(msgs), 200)
    assert code in (0, 130)


@pytest.mark.parametrize("protocol,bundles", [(22, True), (21, False)])
def test_readme_slimevr_command_with_six_emulated_trackers(tmp_path, protocol, bundles):
    """No config file: the trackers announce head, hip, lower arms and lower legs with the
    firmware's SensorPosition numbers (the emulator's, from sensorposition.h) and are placed
    on performer 0; VMC and VRChat reach independent receivers on their ports."""
    rx = {}
    for name, port in (("vmc", 39539), ("vrchat", 9000)):
        if port_free(port, socket.SOCK_DGRAM):
            rx[name] = OscReceiver(port)
    server = Served(command("fip-bridge serve --input slimevr"), tmp_path, tmp_path)
    emu = [sys.executable, str(TESTS / "slimevr_emulator.py"), "--server", "127.0.0.1:6969",
           "--protocol", str(protocol), "--seconds", "12"] + ([] if bundles else ["--no-bundles"])
    trackers = subprocess.Popen(emu, env=env(tmp_path), stdout=subprocess.PIPE, text=True)
    try:
        msgs = collect(14, lambda m: len(frames_of(m)) >= 300)
        osc = {k: r.messages() for k, r in rx.items()}
    finally:
        trackers.terminate()
        said = trackers.communicate(timeout=10)[0]
        code = server.stop()
    assert_streaming(frames_of(msgs), 200)
    err = server.stderr()
    for site in ("head", "pelvis", "left_forearm", "right_forearm", "left_shank", "right_shank"):
        assert f"announces its place: performer 0 {site}" in err, err[-3000:]
    assert "Traceback" not in err
    out = server.stdout()
    assert "SlimeVR trackers (UDP) on udp 127.0.0.1:6969" in out
    assert "udp -> 127.0.0.1:39539" in out and "udp -> 127.0.0.1:9000" in out
    assert "None" not in out, out
    if "vmc" in rx:
        addrs = {a for a, _ in osc["vmc"]}
        assert {"/VMC/Ext/Bone/Pos", "/VMC/Ext/Root/Pos", "/VMC/Ext/T"} <= addrs
        times = [args[0] for a, args in osc["vmc"] if a == "/VMC/Ext/T"]
        assert 0 < min(times) and max(times) < 120   # seconds since the server started
    if "vrchat" in rx:
        addrs = {a for a, _ in osc["vrchat"]}
        assert {f"/tracking/trackers/{i}/{k}" for i in list(range(1, 9)) + ["head"]
                for k in ("position", "rotation")} <= addrs   # the head aligns by default
    assert code in (0, 130)
    want = "connected+bundles" if bundles else "connected"
    assert said.split() == [want] * 6, said   # every tracker answered, bundles as negotiated


@pytest.mark.skipif(shutil.which("socat") is None, reason="socat not installed")
def test_readme_serial_command_with_a_pty_at_dev_ttyusb0(tmp_path):
    if os.path.exists("/dev/ttyUSB0") or not os.access("/dev", os.W_OK):
        pytest.skip("/dev/ttyUSB0 exists (a real device) or /dev is not writable here")
    other = tmp_path / "ttyB"
    socat = subprocess.Popen(["socat", "pty,raw,echo=0,link=/dev/ttyUSB0",
                              f"pty,raw,echo=0,link={other}"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        end = time.monotonic() + 5
        while not (os.path.exists("/dev/ttyUSB0") and other.exists()):
            assert time.monotonic() < end
            time.sleep(0.02)
        shutil.copy(ROOT / "examples" / "performers.toml", tmp_path / "performers.toml")
        server = Served(command("fip-bridge serve --input serial"), tmp_path, tmp_path)
        sender = subprocess.Popen([sys.executable, str(ROOT / "examples" / "send_serial.py"),
                                   "--port", str(other), "--seconds", "20"], cwd=ROOT,
                                  env=env(tmp_path), stderr=subprocess.PIPE)
        try:
            msgs = collect(15, lambda m: len(frames_of(m)) >= 300)
        finally:
            sender.terminate()
            sender.wait(10)
            code = server.stop()
    finally:
        socat.terminate()
        socat.wait(5)
    frames = frames_of(msgs)
    assert_streaming(frames, 200)
    assert all(f["root_position"] is not None for f in frames)   # --translation
    hello = [m for m in msgs if m["type"] in ("hello", "performers")]
    out = server.stdout()
    assert "input serial: serial lines" in out and "on /dev/ttyUSB0 at 115200 baud" in out
    assert "performer 1 (Sam)" in out and "Traceback" not in server.stderr()
    assert code in (0, 130) and hello is not None
