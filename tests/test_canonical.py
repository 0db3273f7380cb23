"""One motion, one label: the canonical SMPL-24 skeleton (``motion.canonical``) makes the same
motion retarget to the same rotations whatever rig it was exported from. Checked against a
second export of the same take (CMU's ASF/AMC against its BVH conversion, through
``fip-bridge motion agree``), on one motion written out on rigs with other rest conventions,
and for rigidity: every SMPL joint rides on its source bone turned by one constant."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tarfile

import pytest
import torch

from fip_bridge.body import joints as J
from fip_bridge.body import rotations as R
from fip_bridge.body.kinematics import local_to_global
from fip_bridge.motion.files import load_motions
from fip_bridge.motion.retarget import JointMap, _Resolver, _source_fk, retarget
from fip_bridge.train.agree import agree_clips, load_clip, weighted

from motion_fixtures import MOCAP, anatomical_motion, smpl_joint_map, smpl_motion, write_smpl_bvh

TAKES = ("02_01", "02_02", "02_03", "02_04", "03_01", "03_02")
need_mocap = pytest.mark.skipif(not (MOCAP / "cmu-bvh.tar.xz").is_file(),
                                reason=f"open mocap corpus not at {MOCAP}")


def _cli(*args, timeout=300):
    r = subprocess.run([sys.executable, "-m", "fip_bridge.cli", *map(str, args)],
                       capture_output=True, text=True, timeout=timeout)
    return r


@pytest.fixture(scope="module")
def cmu_takes(tmp_path_factory):
    """The six CMU takes both archives hold, unpacked as a user would have them."""
    d = tmp_path_factory.mktemp("cmu")
    want = {f"{t[:2]}/{t}{ext}" for t in TAKES for ext in (".amc", ".bvh")} | {"02/02.asf",
                                                                               "03/03.asf"}
    for archive in ("cmu-asfamc", "cmu-bvh"):
        with tarfile.open(MOCAP / f"{archive}.tar.xz", "r:xz") as tf:
            members = [m for m in tf if m.isfile() and m.name.split("/", 1)[-1] in want]
            tf.extractall(d, members=members, filter="data")
    return d


@pytest.mark.slow
@need_mocap
def test_the_shared_cmu_takes_agree_across_their_two_exports(cmu_takes):
    """Before the canonical skeleton the two exports disagreed by SIP 20.2 deg, Ang 22.4 deg,
    Pos 10.8 cm (this command on the same takes). What is left is where the two rigs put
    the joints themselves: the BVH's hand sits ~17 deg forward of its forearm's axis
    (``lHand``'s offset), the ASF's hip centres ~7 deg off the BVH's along the thigh."""
    results = []
    for t in TAKES:
        r = _cli("motion", "agree", cmu_takes / "cmu-asfamc" / t[:2] / f"{t}.amc",
                 cmu_takes / "cmu-bvh" / t[:2] / f"{t}.bvh", "--json")
        assert r.returncode == 0, r.stderr[-2000:]
        out = json.loads(r.stdout)
        assert out["joint_map_a"] == "cmu-asfamc" and out["joint_map_b"] == "cmu-bvh"
        assert out["frames"] > 100 and abs(out["lag_frames"]) < 30
        results.append(out)
    w = weighted(results)
    assert w["SIP"] <= 7.0 and w["Ang"] <= 7.5 and w["Pos"] <= 4.0, w
    # the trunk, the shins and the upper arms: the segments whose frames the body defines
    # (upright standing, the knee's and elbow's hinges) agree to a few degrees
    for joint in ("spine1", "spine2", "spine3", "L_knee", "R_knee", "head", "L_shoulder",
                  "R_shoulder"):
        med = sorted(r["joints"][joint]["global_median_deg"] for r in results)[len(results) // 2]
        assert med < 6.5, (joint, med)


def _rig_variants(tmp_path, local):
    """One SMPL motion on five rigs: SMPL's own, bones turned in the zero pose, an A-pose
    rest, a Z-up world, one spine joint more."""
    g = torch.Generator().manual_seed(7)
    twist = R.axis_angle_to_matrix(torch.randn(24, 3, generator=g, dtype=torch.float64) * 1.2)
    apose = torch.eye(3, dtype=torch.float64).repeat(24, 1, 1)
    for side, sign in (("L", 1.0), ("R", -1.0)):    # arms 45 deg down in the zero pose
        for part in ("collar", "shoulder", "elbow", "wrist", "hand"):
            apose[J.JOINT_INDEX[f"{side}_{part}"]] = R.axis_angle_to_matrix(
                torch.tensor([0.0, 0.0, sign * math.pi / 4], dtype=torch.float64))
    zup = R.axis_angle_to_matrix(torch.tensor([math.pi / 2, 0.0, 0.0], dtype=torch.float64))
    rigs = {"smpl": {}, "twisted": {"twist": twist}, "a-pose": {"twist": apose},
            "z-up": {"world": zup}, "extra-spine": {"extra_spine": True}}
    jmap = smpl_joint_map(tmp_path / "map.json", rest="auto")
    clips = {}
    for name, kw in rigs.items():
        f = tmp_path / f"{name}.bvh"
        write_smpl_bvh(f, local, fps=60, **kw)
        clips[name] = load_clip(str(f), str(jmap))
    return clips


def _motion():
    """Two swings at unrelated rates: no period inside the clip for the time alignment to
    lock onto a cycle away."""
    return smpl_motion(240, fps=60, seed=5) @ smpl_motion(240, fps=23, seed=6)


def test_one_motion_on_rigs_with_other_rest_conventions_agrees_with_itself(tmp_path):
    local = _motion()
    clips = _rig_variants(tmp_path, local)
    for name, clip in clips.items():
        if name == "smpl":
            continue
        r = agree_clips(clip, clips["smpl"])
        assert r["lag_frames"] == 0, name
        assert r["SIP"] < 1.0 and r["Ang"] < 1.0 and r["Pos"] < 1.0, (name, r["SIP"], r["Ang"],
                                                                      r["Pos"])
        worst = max(v["global_median_deg"] for v in r["joints"].values())
        assert worst < 1.0, (name, worst)


def test_an_anatomical_motion_gets_back_smpls_own_rotations_from_any_rig(tmp_path):
    """What identity means: a body standing upright whose knees and elbows bend about their
    hinges (and hips swing forward and back) retargets to exactly the rotations it was
    written with, on SMPL's own rig and on one with every zero-pose frame turned."""
    local = anatomical_motion()
    clips = _rig_variants(tmp_path, local)
    for name in ("smpl", "twisted"):
        got = clips[name].local_rot.double()
        err = torch.rad2deg(R.rotation_angle(got[:, 1:], local[:, 1:]))
        assert float(err.amax()) < 1.0, (name, err.amax(0))


def _first_clip(archive):
    for src in load_motions([str(archive)]):
        return src


@pytest.mark.slow
@pytest.mark.skipif(not MOCAP.is_dir(), reason=f"open mocap corpus not at {MOCAP}")
@pytest.mark.parametrize("archive", ["bandai-1", "cmu-asfamc", "cmu-bvh", "cmu-dance",
                                     "hdm05", "reactidle"])
def test_labels_stay_rigid_to_the_source_bones_on_every_built_in_corpus(archive):
    """G_j(t) = G_rs(t) A_j^T: each SMPL joint's frame is its source bone's turned by one
    constant, so the synthetic sensors follow the real segments. Exactly so for the six
    sensor segments (within 1.5 deg: HDM05's forearm twist axis is not quite along its bone);
    elsewhere only a chain that bends between two mapped joints adds its per-frame fix."""
    src = _first_clip(MOCAP / f"{archive}.tar.xz")
    jmap = JointMap.for_source(src)
    clip, fid = retarget(src, jmap)
    assert fid["pos_max_m"] < 0.02, fid
    res = _Resolver(src, jmap)
    glob_s, _ = _source_fk(torch.as_tensor(src.local_rot, dtype=torch.float64),
                           torch.as_tensor(src.local_trans, dtype=torch.float64), src.parents)
    g_rs = glob_s[:, res.rot_src]
    g = local_to_global(clip.local_rot.double())
    rel = g_rs.transpose(-1, -2) @ g                 # A_j^T per frame: must be constant
    mean = R.orthonormalize(rel.mean(0))
    spread = torch.rad2deg(R.rotation_angle(rel, mean.expand_as(rel)))
    for j in J.SENSOR_SEGMENT:
        assert float(spread[:, j].amax()) < 1.5, (archive, J.JOINT_NAMES[j], spread[:, j].amax())
    # elsewhere too, but for the neck of ASF rigs: its source chain to the head bends at
    # upperneck, which no SMPL joint rides on (the per-frame fix turns the neck with it)
    worst = {J.JOINT_NAMES[j]: float(v) for j, v in enumerate(spread.amax(0)) if v >= 1.5}
    assert set(worst) <= ({"neck"} if archive in ("cmu-asfamc", "hdm05") else set()), worst


@pytest.mark.slow
def test_motion_check_names_the_joints_that_fell_back(tmp_path):
    """A clip that never stands upright (lying down) has no upright frames for the pelvis's
    and trunk's rule: they fall back, and motion check says so."""
    local = smpl_motion(120, fps=60, seed=2)
    lie = R.axis_angle_to_matrix(torch.tensor([math.pi / 2, 0.0, 0.0], dtype=torch.float64))
    local[:, 0] = lie @ local[:, 0]
    f = tmp_path / "40_01.bvh"
    write_smpl_bvh(f, local, fps=60)
    r = _cli("motion", "check", "--source", f, "--joint-map",
             smpl_joint_map(tmp_path / "m.json"), "--json")
    assert r.returncode == 0, r.stderr[-2000:]
    fallback = json.loads(r.stdout)["corpora"]["cmu-bvh"]["canonical_fallback_clips"]
    assert fallback.get("pelvis") == 1 and fallback.get("spine1") == 1, fallback
    text = _cli("motion", "check", "--source", f, "--joint-map", tmp_path / "m.json").stdout
    assert "canonical frame from the parent's" in text and "pelvis 1" in text


@pytest.mark.slow
def test_motion_agree_reports_a_missing_file_in_one_line(tmp_path):
    r = _cli("motion", "agree", tmp_path / "nope.bvh", tmp_path / "nope2.bvh")
    assert r.returncode == 2
    assert r.stderr.strip() == f"fip-bridge: error: {tmp_path / 'nope.bvh'}: no such motion file"


def test_a_clip_too_short_for_any_rule_still_gets_finite_frames():
    """Three frames: every rule lacks weight and falls back, and the fallbacks fit however
    few frames there are (no uninitialised constant reaches the labels)."""
    from fip_bridge.motion.canonical import canonical_frames
    from fip_bridge.motion.retarget import canonical_tpose
    canon = canonical_tpose()
    a, fallback = canonical_frames(torch.eye(3, dtype=torch.float64).expand(3, 24, 3, 3),
                                   canon.expand(3, 24, 3).clone(), canon)
    assert torch.isfinite(a).all() and "pelvis" in fallback
    assert torch.allclose(a @ a.transpose(-1, -2), torch.eye(3, dtype=torch.float64).expand(24, 3, 3),
                          atol=1e-9)
    assert torch.allclose(a, torch.eye(3, dtype=torch.float64).expand(24, 3, 3), atol=1e-6)
