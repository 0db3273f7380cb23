"""The VRChat and VMC outputs read by receivers that apply the other side's own rules:

- VRChat's head alignment (docs.vrchat.com/docs/osc-trackers: the ``head`` addresses align the
  sender's tracking space with VRChat's; the rule as SlimeVR-Server's OSC-trackers receiver,
  ``VRCOSCHandler.kt``, applies it: ``p' = R_off (p - head) + headset``, ``R_off`` the
  headset's yaw times the sent head rotation's inverse, tracker rotations ``R_off R``);
- EVMC4U's bone update (``Assets/EVMC4U/ExternalReceiver.cs``, ``BoneSynchronizeSingle``:
  with ``BonePositionSynchronize``, on by default, ``localPosition = pos`` for every received
  bone; the rotation always)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from pythonosc.osc_message import OscMessage

from fip_bridge.body import rotations
from fip_bridge.body.joints import HUMANOID_BONES, JOINT_INDEX
from fip_bridge.outputs import vmc, vrchat
from fip_bridge.outputs.registry import check_output
from fip_bridge.outputs.vectors import sample_performers, sample_pose


def ry(deg: float) -> np.ndarray:
    """A turn about Unity's Y (the receiver's own maths: Unity Euler ``R = Ry Rx Rz``)."""
    return rotations.euler_to_matrix(torch.tensor([deg, 0.0, 0.0], dtype=torch.float64),
                                     "YXZ").numpy()


def unity_matrix(xyz) -> np.ndarray:
    x, y, z = xyz
    return rotations.euler_to_matrix(torch.tensor([y, x, z], dtype=torch.float64), "YXZ").numpy()


def vrchat_receiver(dgrams, headset_pos, headset_yaw):
    """-> {tracker id: (position, rotation matrix)} as VRChat places them: aligned to the
    headset when the sender sent the head, else as sent."""
    got = {m.address: np.asarray(m.params, dtype=np.float64) for m in map(OscMessage, dgrams)}
    out = {}
    head_p = got.get("/tracking/trackers/head/position")
    head_r = got.get("/tracking/trackers/head/rotation")
    r_off = (ry(headset_yaw) @ unity_matrix(head_r).T if head_r is not None else np.eye(3))
    for i in range(1, 9):
        p = got.get(f"/tracking/trackers/{i}/position")
        if p is None:
            continue
        r = unity_matrix(got[f"/tracking/trackers/{i}/rotation"])
        if head_p is not None:
            p = r_off @ (p - head_p) + np.asarray(headset_pos)
            r = r_off @ r
        out[i] = (p, r)
    return out


def heading(m: np.ndarray) -> float:
    """Unity yaw (degrees) of a rotation's forward (+Z) axis."""
    f = m[:, 2]
    return float(np.degrees(np.arctan2(f[0], f[2])))


def test_vrchat_head_alignment_is_on_by_default_and_keeps_the_body_under_the_headset():
    """The user walked 1.5 m and 2 m across the room and turned 40 deg; FIP (no translation)
    still has them where they started. VRChat aligns the sent head to the headset: the hip
    ends up under the headset, offset and turned exactly as in the pose."""
    pose = sample_pose()
    sent = {m.address: np.asarray(m.params) for m in map(OscMessage, vrchat.vrchat_messages(pose))}
    head_p = sent["/tracking/trackers/head/position"]
    head_yaw = sent["/tracking/trackers/head/rotation"][1]
    headset = head_p + np.array([1.5, 0.0, 2.0])
    placed = vrchat_receiver(vrchat.vrchat_messages(pose), headset, head_yaw + 40.0)
    hip_sent = sent["/tracking/trackers/1/position"]
    hip, hip_r = placed[1]
    np.testing.assert_allclose(hip - headset, ry(40.0) @ (hip_sent - head_p), atol=1e-5)
    assert np.hypot(*(hip - headset)[[0, 2]]) < 0.4      # under the head, as in the pose
    want = heading(unity_matrix(sent["/tracking/trackers/1/rotation"])) + 40.0
    assert abs((heading(hip_r) - want + 180) % 360 - 180) < 1e-3
    # without the head VRChat has nothing to align: the body stays where it was sent
    unaligned = vrchat_receiver(vrchat.vrchat_messages(pose, head=False), headset,
                                head_yaw + 40.0)
    assert np.hypot(*(unaligned[1][0] - headset)[[0, 2]]) > 2.0


def test_vrchat_head_rotation_is_the_heading_only():
    pose = sample_pose()
    sent = {m.address: m.params for m in map(OscMessage, vrchat.vrchat_messages(pose))}
    x, y, z = sent["/tracking/trackers/head/rotation"]
    full = vrchat.unity_euler_degrees(vrchat.quat_matrices(
        vmc.convert_quats(pose.global_quats, "unity", "global_quats")[JOINT_INDEX["head"]]))
    assert x == 0.0 and z == 0.0 and abs(y - full[1]) < 1e-4
    assert abs(full[0]) + abs(full[2]) > 1.0   # the pose's head does pitch or roll


def test_vrchat_head_option():
    assert check_output({"type": "vrchat"})["head"] is True
    assert check_output({"type": "vrchat", "head": False})["head"] is False
    with pytest.raises(ValueError, match="head: expected true or false"):
        check_output({"type": "vrchat", "head": "yes"})


def evmc4u_bone_lengths(dgrams, avatar_offsets: np.ndarray, position_sync: bool) -> dict:
    """The avatar's bone lengths (|local position|) after EVMC4U applies one frame."""
    local = {name: np.asarray(avatar_offsets[j], dtype=np.float64)
             for j, name in enumerate(HUMANOID_BONES) if name is not None}
    for m in map(OscMessage, dgrams):
        if m.address == "/VMC/Ext/Bone/Pos" and position_sync:
            local[m.params[0]] = np.asarray(m.params[1:4], dtype=np.float64)
    return {name: float(np.linalg.norm(p)) for name, p in local.items()}


@pytest.mark.parametrize("mode", vmc.BONE_POSITIONS)
def test_vmc_bone_positions_under_evmc4us_rule(mode):
    pose, performer = sample_pose(), sample_performers()[0]
    off = np.asarray(performer.rest_offsets, dtype=np.float64)
    avatar = off * 0.8                                      # a shorter avatar of its own
    msgs = vmc.vmc_messages(pose, off, 1.0, bone_positions=mode)
    bones = [m.params for m in map(OscMessage, msgs) if m.address == "/VMC/Ext/Bone/Pos"]
    assert len(bones) == 22
    hips = next(b for b in bones if b[0] == "Hips")
    np.testing.assert_allclose(np.linalg.norm(hips[1:4]), np.linalg.norm(off[0]), rtol=1e-5)
    own = evmc4u_bone_lengths(msgs, avatar, position_sync=False)   # the setting unticked
    mine = {n: float(np.linalg.norm(avatar[j])) for j, n in enumerate(HUMANOID_BONES) if n}
    assert own == pytest.approx(mine)                      # its own proportions, either mode
    stock = evmc4u_bone_lengths(msgs, avatar, position_sync=True)
    others = [v for n, v in stock.items() if n != "Hips"]
    if mode == "performer":   # whole, in the performer's proportions (1 / 0.8 of its own)
        assert min(others) > 0.03
        assert stock["LeftLowerLeg"] == pytest.approx(mine["LeftLowerLeg"] / 0.8, rel=1e-5)
    else:                     # every bone on its parent: a placeholder, not a position
        assert max(others) == 0.0


def test_vmc_bone_positions_option():
    assert check_output({"type": "vmc"})["bone_positions"] == "performer"
    assert check_output({"type": "vmc", "bone_positions": "hips"})["bone_positions"] == "hips"
    with pytest.raises(ValueError, match="bone_positions: expected performer or hips"):
        check_output({"type": "vmc", "bone_positions": "avatar"})
