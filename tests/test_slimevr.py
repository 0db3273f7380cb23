"""SlimeVR trackers as the firmware makes them: packets laid out and filled by the emulator
in ``slimevr_emulator.py`` (written from SlimeVR-Tracker-ESP's source, not from the parser),
with a known motion, so acceleration and rotation can be checked to agree in the model frame;
body positions with the firmware's own numbers."""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

import slimevr_emulator as emu
from fip_bridge.body import frames, rotations
from fip_bridge.sensors import registry
from fip_bridge.sensors.wire.slimevr import HANDSHAKE_REPLY, SlimeVRParser
from live_fixtures import interrupt

B = frames.ZUP_TO_YUP.double()   # the tracker's Z-up world in the model frame
MAC = bytes((2, 0, 0, 0, 0, 7))


def expected(k: int, t: float):
    """The motion in the model frame: (orientation wxyz, world acceleration)."""
    q_xyzw, acc_world, _ = emu.state(k, t)
    q = torch.tensor([q_xyzw[3], *q_xyzw[:3]], dtype=torch.float64)
    r = frames.change_basis_rotations(B, rotations.quat_to_matrix(q))
    a = frames.change_basis_points(B, torch.tensor(acc_world, dtype=torch.float64))
    return r.numpy(), a.numpy()


def feed_session(protocol: int, bundles: bool, claimed: int | None = None, frames_n: int = 120,
                 board: str = "DEG_270", **options):
    """One tracker's packets, as firmware with ``protocol`` on a board with IMU_ROTATION
    ``board`` makes them, through a parser with ``options``; ``claimed``: the version the
    handshake says (default: ``protocol``). -> (parser, [(t, sample)])."""
    p = SlimeVRParser(fallback_id="emu", **options)
    p.feed(emu.handshake(0, MAC, protocol if claimed is None else claimed, "0.7.1"), 0.0)
    assert p.outgoing()[0] == HANDSHAKE_REPLY
    p.feed(emu.sensor_info(1, 0, emu.SENSOR_POSITION["POSITION_LEFT_LOWER_ARM"]), 0.0)
    n, out = 2, []
    for f in range(frames_n):
        t = f / 60.0
        q, _, acc = emu.state(3, t)
        q, acc = emu.firmware_wire(q, acc, protocol, board)
        bodies = (emu.rotation_body(0, q), emu.acceleration_body(0, acc))
        if bundles:
            got = p.feed(emu.bundle(n, bodies), t)
            n += 1
        else:
            got = []
            for b in bodies:
                got += p.feed(emu.numbered(n, b), t)
                n += 1
        out += [(t, s) for s in got]
    return p, out


def worst_acc_error(out) -> float:
    return max(np.abs(np.asarray(s.acc) - expected(3, t)[1]).max() for t, s in out[1:])


@pytest.mark.parametrize("protocol,bundles,board,imu_rotation", [
    (21, False, "DEG_270", 270), (22, True, "DEG_270", 270), (22, False, "DEG_270", 270),
    (21, False, "DEG_90", 90), (22, True, "DEG_180", 180), (22, True, "DEG_0", 0)])
def test_acceleration_and_rotation_agree_in_the_model_frame(protocol, bundles, board,
                                                            imu_rotation):
    p, out = feed_session(protocol, bundles, board=board, imu_rotation=imu_rotation)
    assert p.protocol == protocol and p.stats["malformed"] == 0
    assert len(out) == 120
    err_r = []
    assert out[0][1].acc == (0.0, 0.0, 0.0)  # before any acceleration it is sent at once
    for t, s in out:
        got_r = rotations.quat_to_matrix(torch.tensor(s.quat, dtype=torch.float64)).numpy()
        err_r.append(np.abs(got_r - expected(3, t)[0]).max())
    assert max(err_r) < 1e-6
    # float32 on the wire; the motion peaks at 0.05 (2 pi 1.1)^2 = 2.4 m/s^2
    assert worst_acc_error(out) < 1e-5
    assert max(np.linalg.norm(expected(3, t)[1]) for t, _ in out) > 2.0


def test_protocol_21_taken_as_22_disagrees():
    """The check has teeth: the same protocol-21 packets read without the turn are wrong by
    about the acceleration's size."""
    assert worst_acc_error(feed_session(21, False, claimed=22)[1]) > 1.0


def test_slimevr_servers_reading_of_protocol_22_is_180_degrees_off():
    """SlimeVR-Server takes protocol 22 acceleration as already in the rotation's frame
    (``acc_frame = "rotation"``); firmware master's ``o a o^-1`` on a DEG_270 board is not."""
    _, out = feed_session(22, True, acc_frame="rotation")
    assert worst_acc_error(out) > 1.0
    _, out = feed_session(22, True, acc_frame="offset")    # what "auto" picks for 22
    assert worst_acc_error(out) < 1e-5


def test_a_board_with_another_imu_rotation_needs_the_option():
    assert worst_acc_error(feed_session(21, False, board="DEG_90")[1]) > 1.0


def test_firmware_maths_by_hand():
    """A tracker level with its rotation frame on the world (rotation sent: identity), its
    acceleration (1, 2, 3) in that frame, on a DEG_270 board (``o`` = +90 deg about Z,
    src/consts.h DEG_270 = PI / 2): the IMU reads o (1, 2, 3) = (-2, 1, 3), which protocol 21
    sends as read; protocol 22 sends o (-2, 1, 3) o^-1 = (-1, -2, 3). Both land on the model
    frame's (1, 3, -2) (Z up -> Y up: (x, y, z) -> (x, z, -y))."""
    ident = (0.0, 0.0, 0.0, 1.0)
    for protocol, wire in ((21, (-2.0, 1.0, 3.0)), (22, (-1.0, -2.0, 3.0))):
        q, a = emu.firmware_wire(ident, (1.0, 2.0, 3.0), protocol, "DEG_270")
        np.testing.assert_allclose(q, ident, atol=1e-12)
        np.testing.assert_allclose(a, wire, atol=1e-12)
        for acc_frame in ("auto", "imu" if protocol == 21 else "offset"):
            p = SlimeVRParser(acc_frame=acc_frame)
            p.feed(emu.handshake(0, MAC, protocol, "x"), 0.0)
            p.feed(emu.numbered(1, emu.acceleration_body(0, wire)), 0.0)
            assert p.feed(emu.numbered(2, emu.rotation_body(0, ident)), 0.0) == []  # waits
            (s,) = p.feed(emu.numbered(3, emu.acceleration_body(0, wire)), 0.0)
            np.testing.assert_allclose(s.acc, (1.0, 3.0, -2.0), atol=1e-6)
    p = SlimeVRParser(acc_frame="rotation")   # a sender already in the rotation's frame
    p.feed(emu.handshake(0, MAC, 22, "x"), 0.0)
    p.feed(emu.numbered(1, emu.acceleration_body(0, (1.0, 2.0, 3.0))), 0.0)
    p.feed(emu.numbered(2, emu.rotation_body(0, ident)), 0.0)
    (s,) = p.feed(emu.numbered(3, emu.acceleration_body(0, (1.0, 2.0, 3.0))), 0.0)
    np.testing.assert_allclose(s.acc, (1.0, 3.0, -2.0), atol=1e-6)


# SlimeVR-Tracker-ESP src/sensors/sensorposition.h, enum class SensorPosition: the numbers;
# the six FIP sites, then some FIP has none for (named, not placed).
FIRMWARE_POSITIONS = [
    ("POSITION_HEAD", 1, "head", "head"), ("POSITION_HIP", 6, "hip", "pelvis"),
    ("POSITION_LEFT_LOWER_ARM", 13, "left_lower_arm", "left_forearm"),
    ("POSITION_RIGHT_LOWER_ARM", 14, "right_lower_arm", "right_forearm"),
    ("POSITION_LEFT_LOWER_LEG", 9, "left_lower_leg", "left_shank"),
    ("POSITION_RIGHT_LOWER_LEG", 10, "right_lower_leg", "right_shank"),
    ("POSITION_NO", 0, "none", None), ("POSITION_WAIST", 5, "waist", None),
    ("POSITION_LEFT_UPPER_LEG", 7, "left_upper_leg", None),
    ("POSITION_RIGHT_UPPER_LEG", 8, "right_upper_leg", None),
    ("POSITION_LEFT_UPPER_ARM", 15, "left_upper_arm", None),
    ("POSITION_RIGHT_SHOULDER", 20, "right_shoulder", None),
    ("POSITION_LEFT_THUMB_PROXIMAL", 21, "left_thumb_proximal", None),
    ("POSITION_RIGHT_LITTLE_DISTAL", 50, "right_little_distal", None),
]
# SlimeVR-Server TrackerPosition.kt: the ids TrackerPosition.getById maps 1-20 to.
SERVER_IDS = ["HEAD", "NECK", "UPPER_CHEST", "CHEST", "WAIST", "HIP", "LEFT_UPPER_LEG",
              "RIGHT_UPPER_LEG", "LEFT_LOWER_LEG", "RIGHT_LOWER_LEG", "LEFT_FOOT", "RIGHT_FOOT",
              "LEFT_LOWER_ARM", "RIGHT_LOWER_ARM", "LEFT_UPPER_ARM", "RIGHT_UPPER_ARM",
              "LEFT_HAND", "RIGHT_HAND", "LEFT_SHOULDER", "RIGHT_SHOULDER"]


@pytest.mark.parametrize("const,number,name,site", FIRMWARE_POSITIONS)
def test_positions_with_the_firmwares_numbers(const, number, name, site):
    if const in emu.SENSOR_POSITION:
        assert emu.SENSOR_POSITION[const] == number
    q = SlimeVRParser()
    q.feed(emu.handshake(0, MAC, 22, "x"), 0.0)
    q.feed(emu.sensor_info(1, 0, number, tps=True), 0.0)
    assert q.positions == {0: name} and q.stats["malformed"] == 0
    assert q.announced == ({"02:00:00:00:00:07:0": site} if site else {})


def test_every_position_is_named_and_the_servers_ids_agree():
    from fip_bridge.sensors.wire.slimevr_positions import position_name
    assert [position_name(i).upper() for i in range(1, 21)] == SERVER_IDS
    names = [position_name(i) for i in range(51)]
    assert len(set(names)) == 51 and not any(n.startswith("position_") for n in names)
    assert position_name(51) == "position_51"   # newer firmware: still said what it is


def test_unplaced_positions_are_named_in_the_line_that_asks_to_place_them():
    from fip_bridge.server.assign import SiteAssigner
    from fip_bridge.server.config import load_config
    from fip_bridge.server.wiring import _announced
    q = SlimeVRParser("slimevr")
    q.feed(emu.handshake(0, MAC, 22, "x"), 0.0)
    q.feed(emu.sensor_info(1, 0, 5), 0.0)   # POSITION_WAIST
    a = SiteAssigner(load_config(None).performers)
    announced, part = _announced([q], "02:00:00:00:00:07:0")
    line, changed = a.see("slimevr", "02:00:00:00:00:07:0", announced, 0, part)
    assert not changed and "announces waist, which FIP has no site for" in line, line
    q.feed(emu.sensor_info(2, 0, 6), 0.0)   # POSITION_HIP, once the user set it
    announced, part = _announced([q], "02:00:00:00:00:07:0")
    line, changed = a.see("slimevr", "02:00:00:00:00:07:0", announced, 0, part)
    assert changed and "announces its place: performer 0 pelvis" in line, line


def test_old_firmware_sensor_info_and_handshake():
    q = SlimeVRParser()
    q.feed(emu.handshake(0, MAC, 22, "x"), 0.0)
    q.feed(emu.sensor_info(2, 0, 0)[:15], 0.0)   # old firmware: id and state only
    assert q.stats["malformed"] == 0 and q.positions == {}
    q = SlimeVRParser()
    q.feed(emu.HEAD.pack(3, 0) + bytes(12), 0.0)   # board, IMU, MCU only
    assert q.protocol == 0 and q.outgoing() == [HANDSHAKE_REPLY]
    assert math.isfinite(q.stats["handshakes"])


@pytest.mark.parametrize("key,value,needle", [
    ("acc_frame", "sensor", "auto, imu, offset, rotation"),
    ("imu_rotation", 45, "0, 90, 180 or 270"), ("imu_rotation", "DEG_270", "0, 90, 180 or 270")])
def test_the_options_are_checked(key, value, needle):
    spec = registry.get_input("slimevr")
    assert registry.check_input({"type": "slimevr"}, spec)["acc_frame"] == "auto"
    assert registry.check_input({"type": "slimevr"}, spec)["imu_rotation"] == 270
    with pytest.raises(ValueError, match=needle) as e:
        registry.check_input({"type": "slimevr", key: value}, spec)
    assert str(e.value).startswith(key)


@pytest.mark.slow
def test_serve_names_the_positions_it_cannot_place(tmp_path):
    """Live: ``fip-bridge serve`` with emulated trackers (another process) announcing, by the
    firmware's numbers, HIP, WAIST, LEFT_UPPER_LEG and RIGHT_THUMB_PROXIMAL (36): the hip is
    placed, each other is named in the line that asks for it to be placed."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "HOME": str(tmp_path), "FIP_BRIDGE_SENSOR_HOST": "127.0.0.1",
           "PYTHONUNBUFFERED": "1"}
    err = tmp_path / "err.txt"
    server = subprocess.Popen(
        [sys.executable, "-m", "fip_bridge.cli", "serve", "--input", f"slimevr:port={port}",
         "--port", "0", "--runner", "fast"], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
        stderr=open(err, "w"), text=True)
    try:
        end = time.monotonic() + 120
        while "Ctrl-C to stop" not in server.stdout.readline():
            assert server.poll() is None and time.monotonic() < end, err.read_text()[-3000:]
        emu = subprocess.run(
            [sys.executable, str(Path(__file__).parent / "slimevr_emulator.py"), "--server",
             f"127.0.0.1:{port}", "--trackers", "4", "--seconds", "4", "--positions",
             "POSITION_HIP,POSITION_WAIST,POSITION_LEFT_UPPER_LEG,POSITION_RIGHT_THUMB_PROXIMAL"],
            env=env, capture_output=True, text=True, timeout=60)
        assert emu.stdout.split() == ["connected+bundles"] * 4, emu
    finally:
        interrupt(server)
    log = err.read_text()
    assert "02:00:00:00:00:01:0 announces its place: performer 0 pelvis" in log, log[-3000:]
    for k, part in ((2, "waist"), (3, "left upper leg"), (4, "right thumb proximal")):
        assert (f"02:00:00:00:00:{k:02X}:0 is not assigned (announces {part}, which FIP has "
                "no site for)") in log, log[-3000:]
    assert "Traceback" not in log
