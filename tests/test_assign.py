"""Interactive site assignment ("move the sensor on your left forearm now"): the session as a
state machine, the config edit, and end to end through `fip-bridge serve --assign` with six
emulated SlimeVR trackers that announce no position and move one at a time."""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from fip_bridge.body.joints import SENSOR_SITES
from fip_bridge.server.assign import AssignSession, with_sites
from fip_bridge.server.config import from_dict, load_config
from live_fixtures import interrupt

TESTS = Path(__file__).resolve().parent


def yaw(deg: float):
    a = math.radians(deg) / 2
    return (math.cos(a), 0.0, math.sin(a), 0.0)


def test_session_takes_the_sensor_that_clearly_moves():
    s = AssignSession(0, ["left_forearm", "head"], now=0.0, wait_s=5.0)
    assert "move the sensor on your left forearm now" in s.push("x", "a", yaw(0), 0.0)[0].text
    s.push("x", "b", yaw(0), 0.0)
    assert s.push("x", "a", yaw(20), 0.1) == []            # not far enough yet
    assert s.push("x", "b", yaw(20), 0.1) == []            # both moving: ambiguous
    assert s.push("x", "a", yaw(35), 0.2) == []            # 35 vs 20: not clearly one
    s.push("x", "b", yaw(0), 0.3)
    ev = s.push("x", "a", yaw(40), 0.3)
    assert ev[0] == ("assigned", "left_forearm", "x:a", "performer 0: left_forearm <- x:a")
    assert ev[1][:2] == ("prompt", "head") and "your head now" in ev[1].text
    assert s.push("x", "a", yaw(90), 0.4) == []            # taken: not a candidate again
    assert s.poll(5.0) == []
    assert [e.text for e in s.poll(5.5)] == ["performer 0: no sensor moved for head; skipped"]
    assert s.finished and s.results == {"left_forearm": ("x", "a")} and s.skipped == ["head"]


def test_with_sites_edits_one_performer_and_keeps_the_rest():
    text = ('# my set-up\n[server]\nport = 8765\n\n[[performer]]\nid = 0\nname = "A"\n'
            '[performer.sites]\n"udp:7" = "head"   # old\n"udp:8" = "pelvis"\n\n'
            '[[performer]]\nid = 1\n')
    new = with_sites(text, 0, {"slimevr:AA:0": "head", "slimevr:BB:0": "left_forearm"})
    cfg = from_dict(tomllib.loads(new))
    p0, p1 = cfg.performers
    assert p0.sites == {("udp", "8"): 5, ("slimevr", "AA:0"): 4, ("slimevr", "BB:0"): 0}
    assert p1.sites[("*", "1:head")] == 4 and new.startswith("# my set-up")
    new1 = with_sites(new, 1, {"osc:1/head": "head"})             # a table added
    assert from_dict(tomllib.loads(new1)).performers[1].sites == {("osc", "1/head"): 4}
    fresh = with_sites("", 0, {"serial:head": "head"}, "Alex", {"sex": 0.0, "height": 1.8})
    assert load_from(fresh).performers[0].name == "Alex"


def load_from(text: str):
    return from_dict(tomllib.loads(text))


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_serve_assign_with_trackers_moved_one_at_a_time(tmp_path):
    port = free_udp_port()
    env = {**os.environ, "HOME": str(tmp_path), "FIP_BRIDGE_SENSOR_HOST": "127.0.0.1",
           "PYTHONUNBUFFERED": "1"}
    err = tmp_path / "err.txt"
    server = subprocess.Popen(
        [sys.executable, "-m", "fip_bridge.cli", "serve", "--input", f"slimevr:port={port}",
         "--port", "0", "--assign", "--runner", "fast"], cwd=tmp_path, env=env,
        stdout=subprocess.PIPE, stderr=open(err, "w"), text=True)
    try:
        end = time.monotonic() + 120
        while "Ctrl-C to stop" not in server.stdout.readline():
            assert server.poll() is None and time.monotonic() < end, err.read_text()[-3000:]
        emu = subprocess.run([sys.executable, str(TESTS / "slimevr_emulator.py"), "--server",
                              f"127.0.0.1:{port}", "--no-positions", "--sequence", "4", "2.5",
                              "--seconds", "21"], env=env, capture_output=True, text=True,
                             timeout=60)
        assert emu.stdout.split() == ["connected+bundles"] * 6, emu
        end = time.monotonic() + 10
        while "sites written to" not in err.read_text():
            assert time.monotonic() < end, err.read_text()[-3000:]
            time.sleep(0.1)
    finally:
        interrupt(server)
    log = err.read_text()
    assert "move the sensor on your left forearm now" in log and "Traceback" not in log
    assert log.count("is not assigned (announces no body position)") == 6
    cfg = load_config(tmp_path / "performers.toml")
    want = {("slimevr", f"02:00:00:00:00:{k + 1:02X}:0"): k for k in range(6)}
    assert cfg.performers[0].sites == want, (cfg.performers[0].sites, SENSOR_SITES)


@pytest.mark.slow
def test_assign_from_a_websocket_client_as_the_viewer_does(tmp_path):
    """The viewer's "Assign sensors": the ``assign`` command, then ``assign`` messages to that
    client (prompt, assigned, ... done) while the trackers move one at a time; the result
    lands in the server's --config file, which kept its other tables."""
    import msgpack
    from websockets.sync.client import connect
    port = free_udp_port()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        ws_port = s.getsockname()[1]
    conf = tmp_path / "show.toml"
    conf.write_text('[server]\nfps = 60.0\n\n[[performer]]\nid = 0\nname = "Kim"\n')
    env = {**os.environ, "HOME": str(tmp_path), "FIP_BRIDGE_SENSOR_HOST": "127.0.0.1"}
    err = tmp_path / "err.txt"
    server = subprocess.Popen(
        [sys.executable, "-u", "-m", "fip_bridge.cli", "serve", "--input", f"slimevr:port={port}",
         "--port", str(ws_port), "--config", str(conf), "--runner", "fast"], cwd=tmp_path,
        env=env, stdout=subprocess.PIPE, stderr=open(err, "w"), text=True)
    emu = None
    try:
        end = time.monotonic() + 120
        while "Ctrl-C to stop" not in server.stdout.readline():
            assert server.poll() is None and time.monotonic() < end, err.read_text()[-3000:]
        emu = subprocess.Popen([sys.executable, str(TESTS / "slimevr_emulator.py"), "--server",
                                f"127.0.0.1:{port}", "--no-positions", "--sequence", "4", "2.5",
                                "--seconds", "21"], env=env, stdout=subprocess.DEVNULL)
        got = []
        with connect(f"ws://127.0.0.1:{ws_port}/ws") as ws:
            time.sleep(2.0)   # the trackers connect and stream, still
            ws.send(msgpack.packb({"type": "assign", "performer": 0, "id": 7}))
            end = time.monotonic() + 40
            while time.monotonic() < end and not (got and got[-1].get("state") in ("done", "failed")):
                m = msgpack.unpackb(ws.recv(timeout=5))
                if m["type"] in ("assign", "ack", "error") and m.get("request") != "subscribe":
                    got.append(m)
    finally:
        if emu is not None:
            emu.terminate()
            emu.wait(10)
        interrupt(server)
    assert got[0] == {"type": "ack", "id": 7, "request": "assign"}, got[:2]
    steps = [(m["state"], m["site"]) for m in got[1:]]
    want = []
    for site in SENSOR_SITES:
        want += [("prompt", site), ("assigned", site)]
    assert steps == want + [("done", "")], steps
    assert got[2]["device"] == "slimevr:02:00:00:00:00:01:0"
    assert "move the sensor on your left forearm now" in got[1]["message"]
    cfg = load_config(conf)
    assert cfg.performers[0].name == "Kim" and cfg.fps == 60.0
    assert cfg.performers[0].sites == {("slimevr", f"02:00:00:00:00:{k + 1:02X}:0"): k
                                       for k in range(6)}
