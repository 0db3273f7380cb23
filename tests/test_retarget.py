"""Retargeting onto SMPL-24 and resampling to 60 Hz."""

import math

import numpy as np
import pytest
import torch

from fip_bridge.body import joints as J
from fip_bridge.body import rotations as R
from fip_bridge.body.kinematics import forward_kinematics, local_to_global
from fip_bridge.motion.bvh import load_bvh
from fip_bridge.motion.files import load_motions
from fip_bridge.motion.resample import resample, trim_glitches
from fip_bridge.motion.retarget import JointMap, Retargeted, canonical_tpose, retarget

from motion_fixtures import MOCAP, anatomical_motion, smpl_joint_map, smpl_motion, write_smpl_bvh


def _angle_deg(a, b):
    return torch.rad2deg(R.rotation_angle(a.double(), b.double()))


def test_smpl_named_bvh_round_trips(tmp_path):
    local = anatomical_motion(120)
    write_smpl_bvh(tmp_path / "a.bvh", local, fps=60)
    src = load_bvh(tmp_path / "a.bvh", unit="cm")
    clip, fid = retarget(src, JointMap.load(smpl_joint_map(tmp_path / "m.json")))
    assert fid["pos_max_m"] < 1e-4 and fid["dir_max_deg"] < 0.05
    # the rotations are the ones the file was written from: the canonical frames of an
    # anatomical motion are SMPL's own (within 0.2 deg: the fits average over frames)
    assert _angle_deg(clip.local_rot[:, list(J.REGRESSED_JOINTS)], local[:, list(J.REGRESSED_JOINTS)]).max() < 0.2
    assert torch.allclose(clip.rest_joints.double(), canonical_tpose(), atol=1e-5)


def test_a_zero_pose_that_is_not_a_tpose_changes_no_label(tmp_path):
    """Every joint frame turned by a constant rotation, as in Bandai's rig: the zero pose is
    not a T-pose. The labels come from the body's geometry, so the zero pose and a reference
    frame (a T-pose, frame 0) give the same rotations, the written ones; taking the rig's
    frames as they are (a fixed ``"rest": {"rotations": ...}`` of identities) is far off."""
    g = torch.Generator().manual_seed(3)
    twist = R.axis_angle_to_matrix(torch.randn(24, 3, generator=g, dtype=torch.float64) * 1.2)
    local = anatomical_motion(120)
    write_smpl_bvh(tmp_path / "t.bvh", local, fps=60, twist=twist)
    src = load_bvh(tmp_path / "t.bvh", unit="cm")
    clip_zero, _ = retarget(src, JointMap.load(smpl_joint_map(tmp_path / "z.json")))
    clip, fid = retarget(src, JointMap.load(smpl_joint_map(tmp_path / "f.json", {"frame": 0})))
    as_is = {"rotations": [[1.0, 0.0, 0.0, 0.0]] * 24}
    clip_as_is, _ = retarget(src, JointMap.load(smpl_joint_map(tmp_path / "r.json", as_is)))
    want = local_to_global(local)
    got = local_to_global(clip.local_rot.double())
    assert fid["pos_max_m"] < 1e-4
    assert _angle_deg(got, want).max() < 0.5
    assert _angle_deg(local_to_global(clip_zero.local_rot.double()), got).max() < 0.2
    assert _angle_deg(local_to_global(clip_as_is.local_rot.double()), want).mean() > 10


def test_resample_120_subsamples_and_30_slerps():
    local = smpl_motion(61, fps=120)
    root = torch.randn(61, 3)
    clip = Retargeted("c", local.float(), root, canonical_tpose().float(), 120.0)
    half = resample(clip)
    assert half.fps == 60 and half.local_rot.shape[0] == 31
    assert torch.equal(half.local_rot[5], clip.local_rot[10]) and torch.equal(half.root_pos[5], root[10])
    # 30 Hz: a constant-rate turn about Y; the inserted frames sit exactly halfway
    ang = torch.arange(10, dtype=torch.float64) * 0.2
    rot = R.axis_angle_to_matrix(torch.stack((0 * ang, ang, 0 * ang), -1))[:, None].repeat(1, 24, 1, 1)
    clip30 = Retargeted("d", rot.float(), torch.arange(10.0)[:, None].repeat(1, 3), canonical_tpose().float(), 30.0)
    up = resample(clip30)
    assert up.local_rot.shape[0] == 19
    mid = R.matrix_to_axis_angle(up.local_rot[1::2, 0].double())[:, 1]
    assert torch.allclose(mid, ang[:-1] + 0.1, atol=1e-5)
    assert torch.allclose(up.root_pos[1::2, 0], torch.arange(9.0) + 0.5)


def test_trim_glitches_cuts_a_teleport_and_keeps_the_longest_run():
    local = smpl_motion(240, fps=60)
    root = torch.zeros(240, 3)
    root[150:, 0] = 2.0  # the body jumps 2 m in one frame
    clip = Retargeted("g", local.float(), root, canonical_tpose().float(), 60.0)
    out = trim_glitches(clip)
    assert out.local_rot.shape[0] < 150 and out.meta["trimmed"][0] == 0
    clean = Retargeted("h", local.float(), torch.zeros(240, 3), canonical_tpose().float(), 60.0)
    assert trim_glitches(clean) is clean


def test_joint_map_errors_are_clear(tmp_path):
    (tmp_path / "bad.json").write_text('{"name": "x", "joints": {"pelvis": "hip"}}')
    with pytest.raises(ValueError, match="lacks SMPL joints"):
        JointMap.load(tmp_path / "bad.json")
    write_smpl_bvh(tmp_path / "a.bvh", smpl_motion(10), fps=60)
    src = load_bvh(tmp_path / "a.bvh")   # SMPL's own joint names: no built-in map, guessed
    clip, fid = retarget(src)
    assert clip.meta["joint_map"] == "auto" and fid["pos_mean_m"] < 1e-4
    src.joint_names = [f"bone{i}" for i in range(len(src.joint_names))]
    with pytest.raises(KeyError, match="cannot tell which of its joints"):
        retarget(src)


# -- the real corpus ----------------------------------------------------------------------

needs_mocap = pytest.mark.skipif(not MOCAP.is_dir(), reason=f"open mocap corpus not at {MOCAP}")

# Thresholds: rigs whose mapped joints are joints of the source (BVH) retarget exactly, so
# float error (1 mm) bounds them. ASF joints sit at bone starts, so SMPL's rigid pelvis and
# chest carry children that ride on two source bones (hips on the root, spine1 on the
# lower back): a best fit leaves about 1 cm (mean) of the flexible spine unfollowed.
FIDELITY = {"cmu-bvh": (0.001, 0.005, 0.1), "bandai-1": (0.001, 0.005, 0.1),
            "bandai-2": (0.001, 0.005, 0.1), "cmu-asfamc": (0.02, 0.08, 5.0)}


@needs_mocap
@pytest.mark.parametrize("archive", ["cmu-bvh", "cmu-asfamc", "bandai-1", "bandai-2"])
def test_fidelity_on_the_real_corpus(archive):
    mean_max, max_max, dir_mean = FIDELITY[archive]
    for i, src in zip(range(3), load_motions([MOCAP / f"{archive}.tar.xz"])):
        clip, fid = retarget(src)
        assert fid["pos_mean_m"] < mean_max and fid["pos_max_m"] < max_max, (src.name, fid)
        assert fid["dir_mean_deg"] < dir_mean, (src.name, fid)
        # the subject's own skeleton is a T-pose: arms out along +-X, legs down, head up
        r = clip.rest_joints
        arm = (r[20] - r[16]) / (r[20] - r[16]).norm()
        assert arm[0] > 0.97 and ((r[18] - r[16]) / (r[18] - r[16]).norm())[0] > 0.97
        assert ((r[7] - r[4]) / (r[7] - r[4]).norm())[1] < -0.95 and r[15, 1] > r[12, 1]


@needs_mocap
def test_bandai_knees_bend_about_the_tpose_hinge_axis():
    """SMPL-style rotations even though Bandai's zero pose is a straight line: the knee
    must flex about the body's left-right axis (X) in every clip, a fixed rig convention."""
    for i, src in zip(range(4), load_motions([MOCAP / "bandai-1.tar.xz"])):
        clip, _ = retarget(src)
        aa = R.matrix_to_axis_angle(clip.local_rot[:, 4].double())
        bent = aa.norm(dim=-1) > 0.3
        if bent.sum() < 10:
            continue
        axis = (aa[bent] / aa[bent].norm(dim=-1, keepdim=True)).mean(0)
        assert abs(axis[0]) > 0.9, (src.name, axis)


@needs_mocap
@pytest.mark.parametrize("archive", ["cmu-bvh", "cmu-asfamc", "bandai-1", "cmu-dance", "reactidle"])
def test_no_builtin_map_leaves_a_joints_turn_undetermined(archive):
    """A joint whose children all sit at one point has no fitted turn about them: it jumps
    from frame to frame (ReActIdle's chest did, ~70 deg a frame, before its collars moved)."""
    src = next(iter(load_motions([MOCAP / f"{archive}.tar.xz"])))
    clip, _ = retarget(src)
    g = local_to_global(clip.local_rot.double(), J.PARENTS)
    rel = g[1:].transpose(-1, -2) @ g[:-1]
    step = torch.rad2deg(torch.acos(((rel.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)))
    worst = step.median(0).values.max()
    assert worst < 5.0, (archive, J.JOINT_NAMES[int(step.median(0).values.argmax())], float(worst))
