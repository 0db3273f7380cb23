"""Rigs no built-in map knows: the joint map guessed from names and tree (``motion.automap``)
reproduces the built-in maps on the real corpora renamed to other rigs' conventions, Z-up
files included, and says what it cannot find."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tarfile

import numpy as np
import pytest
import torch

from fip_bridge.body import joints as J
from fip_bridge.body import kinematics as K
from fip_bridge.motion.automap import guess_map, split_name
from fip_bridge.motion.bvh import load_bvh
from fip_bridge.motion.retarget import JointMap, retarget

from motion_fixtures import MOCAP

needs_mocap = pytest.mark.skipif(not MOCAP.is_dir(), reason=f"open mocap corpus not at {MOCAP}")
CMU_CLIP = "cmu-bvh/09/09_03.bvh"   # a short CMU BVH take (Daz rig), 09 is a training subject

_SIDES = {"l": "Left", "r": "Right"}
MIXAMO = {"hip": "mixamorig:Hips", "abdomen": "mixamorig:Spine", "chest": "mixamorig:Spine1",
          "neck": "mixamorig:Neck", "head": "mixamorig:Head",
          **{f"{s}{a}": f"mixamorig:{side}{b}" for s, side in _SIDES.items() for a, b in (
              ("Collar", "Shoulder"), ("Shldr", "Arm"), ("ForeArm", "ForeArm"), ("Hand", "Hand"),
              ("Mid1", "HandMiddle1"), ("Thigh", "UpLeg"), ("Shin", "Leg"), ("Foot", "Foot"))}}
BIPED = {"hip": "Bip01_Pelvis", "abdomen": "Bip01_Spine", "chest": "Bip01_Spine1",
         "neck": "Bip01_Neck", "head": "Bip01_Head",
         **{f"{s}{a}": f"Bip01_{s.upper()}_{b}" for s in "lr" for a, b in (
             ("Collar", "Clavicle"), ("Shldr", "UpperArm"), ("ForeArm", "Forearm"),
             ("Hand", "Hand"), ("Thigh", "Thigh"), ("Shin", "Calf"), ("Foot", "Foot"))}}


def _cmu_text() -> str:
    with tarfile.open(MOCAP / "cmu-bvh.tar.xz") as t:
        return t.extractfile(CMU_CLIP).read().decode()


def _renamed(text: str, names: dict) -> str:
    head, motion = text.split("MOTION", 1)
    head = re.sub(r"\b(ROOT|JOINT)(\s+)(\S+)", lambda m: m[1] + m[2] + names.get(m[3], m[3]), head)
    return head + "MOTION" + motion


def _global(clip) -> torch.Tensor:
    return K.local_to_global(clip.local_rot.double(), J.PARENTS)


@pytest.mark.parametrize("name, want", [
    ("LeftUpLeg", ("L", "upleg")), ("lThigh", ("L", "thigh")), ("UpperLeg_L", ("L", "upperleg")),
    ("thigh.L", ("L", "thigh")), ("Bip01 R Calf", ("R", "calf")), ("lfemur", ("L", "femur")),
    ("mixamorig:RightForeArm", ("R", "forearm")), ("DEF-upper_arm.R", ("R", "upperarm")),
    ("CC_Base_L_Clavicle", ("L", "clavicle")), ("spine.001", (None, "spine")),
    ("Spine2", (None, "spine")), ("LHipJoint", ("L", "hipjoint")), ("rShldr", ("R", "shldr")),
    ("lowerleg", (None, "lowerleg")), ("root", (None, "root")),
    ("LeftForeArmTwist", ("L", None)), ("HeadTop_End", (None, None))])
def test_split_name_reads_the_usual_conventions(name, want):
    assert split_name(name) == want


@pytest.mark.slow
@needs_mocap
@pytest.mark.parametrize("rig", [MIXAMO, BIPED], ids=["mixamo", "biped"])
def test_a_renamed_cmu_clip_retargets_as_the_builtin_map_does(rig):
    text = _cmu_text()
    ref, _ = retarget(load_bvh(text, name="09_03"))
    src = load_bvh(_renamed(text, rig), name="09_03")
    with pytest.raises(KeyError):
        retarget(src, JointMap.builtin("cmu-bvh"))   # the Daz names are gone
    got, fid = retarget(src)                       # no built-in map fits: guessed
    assert got.meta["joint_map"] == "auto" and fid["pos_mean_m"] < 1e-4
    assert torch.allclose(_global(got), _global(ref), atol=1e-4)
    assert torch.allclose(got.root_pos, ref.root_pos, atol=1e-5)
    assert torch.allclose(got.rest_joints, ref.rest_joints, atol=1e-5)


@pytest.mark.slow
@needs_mocap
def test_a_z_up_file_is_turned_upright():
    src = load_bvh(_renamed(_cmu_text(), MIXAMO), name="09_03")
    ref, _ = retarget(src)
    up = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])   # +Y -> +Z: the same take, Z up,
    src.local_rot[:] = up @ src.local_rot @ up.T            # every frame and bone written
    src.local_trans[:] = src.local_trans @ up.T             # in the turned world's axes
    src.offsets[:] = src.offsets @ up.T
    src.end_sites = {j: up @ e for j, e in src.end_sites.items()}
    got, _ = retarget(src)
    assert torch.allclose(_global(got), _global(ref), atol=1e-4)
    assert torch.allclose(got.root_pos, ref.root_pos, atol=1e-5)


@needs_mocap
def test_a_rig_whose_zero_pose_is_no_pose_takes_a_standing_frame():
    """Bandai's bones lie along local X (its zero pose is a line): renamed, the guess finds
    the body's upright frame, and the result still reproduces the source's joints."""
    from fip_bridge.motion.files import load_motions
    src = next(iter(load_motions([MOCAP / "bandai-1.tar.xz"])))
    names = {"Chest": "Spine1", **{f"{a}_{s}": f"{side}{b}"
             for s, side in (("L", "Left"), ("R", "Right")) for a, b in (("Shoulder", "Shoulder"), ("UpperArm", "Arm"), ("LowerArm", "ForeArm"),
                          ("Hand", "Hand"), ("UpperLeg", "UpLeg"), ("LowerLeg", "Leg"),
                          ("Foot", "Foot"), ("Toes", "ToeBase"))}}
    src.joint_names = [names.get(n, n) for n in src.joint_names]
    src.meta["corpus"] = "custom"
    ref, _ = retarget(next(iter(load_motions([MOCAP / "bandai-1.tar.xz"]))))
    got, fid = retarget(src)
    assert got.meta["joint_map"] == "auto" and fid["pos_mean_m"] < 1e-3
    assert (got.rest_joints - ref.rest_joints).norm(dim=-1).max() < 0.01   # the same skeleton
    legs = [J.JOINT_INDEX[n] for n in ("L_hip", "R_hip", "L_knee", "R_knee")]
    rel = _global(got)[:, legs].transpose(-1, -2) @ _global(ref)[:, legs]
    ang = torch.rad2deg(torch.acos(((rel.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)))
    assert float(ang.median()) < 20.0   # legs agree with the rig's hand-fixed rest frames


@pytest.mark.slow
def test_a_rig_without_legs_is_refused_by_name(tmp_path):
    bvh = """HIERARCHY
ROOT Hips
{
  OFFSET 0 100 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 20 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT Head
    {
      OFFSET 0 30 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0 10 0
      }
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0166667
0 100 0 0 0 0 0 0 0 0 0 0
0 100 0 0 0 0 0 0 0 0 0 0
"""
    with pytest.raises(KeyError, match=r"L_ankle.*--joint-map"):
        guess_map(load_bvh(bvh, name="torso"))
    f = tmp_path / "torso.bvh"
    f.write_text(bvh)
    r = subprocess.run([sys.executable, "-m", "fip_bridge.cli", "motion", "check", "--source",
                        str(f)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "skipped 1" in r.stdout and "L_ankle" in r.stdout, r.stdout


@pytest.mark.slow
@needs_mocap
def test_cli_checks_writes_and_evaluates_a_renamed_rig(tmp_path):
    """As a user with a Mixamo-named export: ``motion check --write-map`` shows the guess,
    the written map reads back with ``--joint-map``, and ``evaluate`` scores the clip as it
    scores the original file."""
    orig, renamed = tmp_path / "cmu" / "09_03.bvh", tmp_path / "mine" / "09_03.bvh"
    orig.parent.mkdir(), renamed.parent.mkdir()
    orig.write_text(_cmu_text())
    renamed.write_text(_renamed(_cmu_text(), MIXAMO))
    cli = [sys.executable, "-m", "fip_bridge.cli"]
    jmap = tmp_path / "mine.json"
    r = subprocess.run(cli + ["motion", "check", "--source", str(renamed), "--write-map", str(jmap),
                              "--json"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    (corpus, row), = json.loads(r.stdout)["corpora"].items()
    assert row["joint_maps"] == ["auto"] and row["pos_mean_mm"] < 0.1
    written = json.loads(jmap.read_text())
    assert written["joints"]["L_knee"] == "mixamorig:LeftLeg" and written["rest"] == "auto"
    again = subprocess.run(cli + ["motion", "check", "--source", str(renamed), "--write-map",
                                  str(jmap)], capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "not overwriting" in again.stderr
    scores = []
    for src, extra in ((orig, []), (renamed, []), (renamed, ["--joint-map", str(jmap)])):
        r = subprocess.run(cli + ["evaluate", "--checkpoint", "default", "--source", str(src),
                                  "--json", "--quiet", "--runner", "fast", *extra],
                           capture_output=True, text=True, timeout=300)   # fast: ~4x eager
        assert r.returncode == 0, r.stderr[-2000:]
        scores.append(json.loads(r.stdout))
    for s in scores[1:]:
        assert s["frames"] == scores[0]["frames"] > 30
        for k in ("SIP", "Ang", "Pos"):
            assert abs(s[k] - scores[0][k]) < 1e-3, (k, s[k], scores[0][k])
