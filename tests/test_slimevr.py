"""SlimeVR trackers by protocol version: packets laid out as the firmware sends them (the
emulator in ``slimevr_emulator.py``, written from the protocol, not from the parser), with a
known motion, so acceleration and rotation can be checked to agree in the model frame."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import slimevr_emulator as emu
from fip_bridge.body import frames, rotations
from fip_bridge.sensors.wire.slimevr import HANDSHAKE_REPLY, SlimeVRParser

B = frames.ZUP_TO_YUP.double()   # the tracker's Z-up world in the model frame


def expected(k: int, t: float):
    """The motion in the model frame: (orientation wxyz, world acceleration)."""
    q_xyzw, acc_world, _ = emu.state(k, t)
    q = torch.tensor([q_xyzw[3], *q_xyzw[:3]], dtype=torch.float64)
    r = frames.change_basis_rotations(B, rotations.quat_to_matrix(q))
    a = frames.change_basis_points(B, torch.tensor(acc_world, dtype=torch.float64))
    return r.numpy(), a.numpy()


def feed_session(protocol: int, bundles: bool, claimed: int | None = None, frames_n: int = 120):
    """One tracker's packets through a parser; ``claimed``: the version the handshake says
    (default: the one the packets are laid out for). -> [(t, sample)]."""
    p = SlimeVRParser(fallback_id="emu")
    mac = bytes((2, 0, 0, 0, 0, 7))
    p.feed(emu.handshake(0, mac, protocol if claimed is None else claimed, "0.7.1"), 0.0)
    assert p.outgoing()[0] == HANDSHAKE_REPLY
    p.feed(emu.sensor_info(1, 0, emu.POSITIONS["left_lower_arm"]), 0.0)
    n, out = 2, []
    for f in range(frames_n):
        t = f / 60.0
        q, _, acc = emu.state(3, t)
        bodies = (emu.rotation_body(0, q),
                  emu.acceleration_body(0, emu.wire_acceleration(acc, protocol)))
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


@pytest.mark.parametrize("protocol,bundles", [(21, False), (22, True), (22, False)])
def test_acceleration_and_rotation_agree_in_the_model_frame(protocol, bundles):
    p, out = feed_session(protocol, bundles)
    assert p.protocol == protocol and p.stats["malformed"] == 0
    assert len(out) == 120
    err_a, err_r = [], []
    assert out[0][1].acc == (0.0, 0.0, 0.0)  # before any acceleration it is sent at once
    for i, (t, s) in enumerate(out):
        r, a = expected(3, t)
        got_r = rotations.quat_to_matrix(torch.tensor(s.quat, dtype=torch.float64)).numpy()
        err_r.append(np.abs(got_r - r).max())
        if i:
            err_a.append(np.abs(np.asarray(s.acc) - a).max())
    assert max(err_r) < 1e-6
    # float32 on the wire; the motion peaks at 0.05 (2 pi 1.1)^2 = 2.4 m/s^2
    assert max(err_a) < 1e-5 and max(np.linalg.norm(expected(3, t)[1]) for t, _ in out) > 2.0


def test_protocol_21_taken_as_22_disagrees():
    """The check has teeth: the same protocol-21 packets read without the turn are wrong by
    about the acceleration's size."""
    _, out = feed_session(21, False, claimed=22)
    worst = max(np.abs(np.asarray(s.acc) - expected(3, t)[1]).max() for t, s in out[1:])
    assert worst > 1.0


def test_sensor_position_is_announced():
    p, out = feed_session(22, True, frames_n=2)
    assert p.positions == {0: "left_lower_arm"}
    assert p.announced == {"02:00:00:00:00:07:0": "left_forearm"}
    assert out[0][1].device == "02:00:00:00:00:07:0"
    q = SlimeVRParser()
    q.feed(emu.handshake(0, bytes((2, 0, 0, 0, 0, 8)), 22, "x"), 0.0)
    q.feed(emu.sensor_info(1, 0, 6), 0.0)   # left upper leg: FIP has no site there
    assert q.positions == {0: "left_upper_leg"} and q.announced == {}
    q.feed(emu.sensor_info(2, 0, 0) [:15], 0.0)   # old firmware: id and state only
    assert q.stats["malformed"] == 0


def test_handshake_without_a_version_is_old_firmware():
    q = SlimeVRParser()
    q.feed(emu.HEAD.pack(3, 0) + bytes(12), 0.0)   # board, IMU, MCU only
    assert q.protocol == 0 and q.outgoing() == [HANDSHAKE_REPLY]
    assert math.isfinite(q.stats["handshakes"])
