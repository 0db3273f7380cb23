"""The honest split and the data that feeds it: performers never in two splits (on the real
corpus), mirrored clips, the new archives' performer ids, family-balanced windows with
short clips, the realistic (instantaneous) sensor synthesis, and evaluation of held-out
performers through the command line."""

from __future__ import annotations

import json
import subprocess
import sys
import tarfile
from collections import defaultdict

import numpy as np
import pytest
import torch

from fip_bridge.body.joints import JOINT_INDEX, MIRROR_JOINTS
from fip_bridge.motion.files import guess_meta
from fip_bridge.motion.retarget import Retargeted
from fip_bridge.train.dataset import (HOLDOUT, TRAINED, assign_splits, in_split, mirror_clip,
                                      subject_key)
from fip_bridge.train.shards import iter_sequences, read_manifest
from fip_bridge.train.windows import WindowData, parse_weights

from motion_fixtures import MOCAP, smpl_joint_map, smpl_motion, write_smpl_bvh

ARCHIVES = sorted(MOCAP.glob("*.tar.xz")) if MOCAP.is_dir() else []


def _members(archive):
    with tarfile.open(archive, "r:xz") as tf:
        return [m.name for m in tf if m.isfile() and m.name.lower().endswith((".bvh", ".amc"))]


@pytest.mark.slow
@pytest.mark.skipif(not ARCHIVES, reason=f"open mocap corpus not at {MOCAP}")
def test_no_performer_of_the_real_corpus_is_in_two_splits():
    """Every clip of the open corpus gets a performer group; the split is by group, every
    held-out group exists in the corpus, and no performer id lands in two splits."""
    clips_of: dict[str, list[str]] = defaultdict(list)
    for archive in ARCHIVES:
        for name in _members(archive):
            meta = guess_meta(f"{archive}::{name}")
            assert meta["subject"], name
            clips_of[subject_key(meta)].append(name)
    split = assign_splits({g: len(c) for g, c in clips_of.items()}, seed=0)
    for sp, groups in HOLDOUT.items():
        for g in groups:
            assert g in clips_of, f"held-out performer {g} is not in the corpus"
            assert split[g] == sp
    # the CMU subjects: ASF/AMC and BVH of one subject share its group, so one split
    by_subject: dict[str, set] = defaultdict(set)
    for g, names in clips_of.items():
        by_subject[g].add(split[g])
    assert all(len(s) == 1 for s in by_subject.values())
    assert {"cmu:salsa", "cmu:indian", "cmu:martial"} <= set(clips_of)
    assert len([g for g in clips_of if g.startswith("reactidle:")]) == 14  # 22 clips, 14 ids
    # each family trains on someone and tests on someone
    assert sorted(g for g in clips_of if g.startswith("hdm05:")) == [
        "hdm05:bd", "hdm05:bk", "hdm05:dg", "hdm05:mm", "hdm05:tr"]   # five actors
    assert split["hdm05:dg"] == "test" and split["hdm05:mm"] == "val"
    for fam in ("cmu", "bandai", "reactidle", "hdm05"):
        got = {split[g] for g in clips_of if g.startswith(fam + ":")}
        assert {"train", "test"} <= got, (fam, got)
    # the shipped model's training groups are exactly this split's train groups
    assert TRAINED == {g for g in clips_of if split[g] == "train"}
    for g in clips_of:
        assert [sp for sp in ("train", "val", "test") if in_split(g, sp)] == [split[g]], g


def test_people_the_corpus_never_had_count_as_test():
    assert in_split("cmu:05", "test") and in_split("reactidle:099", "test")
    assert not in_split("cmu:05", "train") and not in_split("cmu:05", "val")
    assert not in_split("cmu:02", "test") and not in_split("cmu:10", "test")


def test_new_archives_name_their_performers():
    salsa_a = guess_meta("x/cmu-dance.tar.xz::cmu-dance/salsa/03.bvh")
    salsa_b = guess_meta("x/cmu-dance.tar.xz::cmu-dance/salsa/18.bvh")   # 03's partner
    assert subject_key(salsa_a) == subject_key(salsa_b) == "cmu:salsa"
    assert guess_meta("r.tar.xz::reactidle/acted/003_acted.bvh")["subject"] == "003"
    assert subject_key(guess_meta("r.tar.xz::reactidle/genuine/003_genuine.bvh")) == "reactidle:003"
    assert guess_meta("r.tar.xz::reactidle/genuine/003_genuine.bvh")["licence"] == "MIT"
    take = guess_meta("h.tar.xz::hdm05/bk/HDM_bk_hopBothLegs1hops_003_120.amc")
    assert subject_key(take) == "hdm05:bk" and take["licence"] == "CC-BY-SA-3.0"
    assert subject_key(guess_meta("hdm05/dg/HDM_dg.asf")) == "hdm05:dg"


def test_mirror_clip_swaps_sides_and_reflects_x():
    from fip_bridge.body import kinematics as K
    local = smpl_motion(20, seed=3)
    rest = torch.randn(24, 3, dtype=torch.float64) * 0.1
    rest[0] = 0
    clip = Retargeted("c", local.float(), torch.randn(20, 3), rest.float(), 60.0, {})
    m = mirror_clip(clip)
    assert m.name == "c~mirror" and MIRROR_JOINTS[JOINT_INDEX["L_wrist"]] == JOINT_INDEX["R_wrist"]
    _, p = K.forward_kinematics(clip.local_rot.double(), clip.rest_joints.double(), clip.root_pos.double())
    _, q = K.forward_kinematics(m.local_rot.double(), m.rest_joints.double(), m.root_pos.double())
    flip = torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64)
    assert torch.allclose(q, (p * flip)[:, list(MIRROR_JOINTS)], atol=1e-5)
    assert torch.allclose(torch.linalg.det(m.local_rot.double()), torch.ones(20, 24, dtype=torch.float64), atol=1e-5)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """A real build (CLI) of three subjects with mirroring and mixed stencils; one clip is
    shorter than the training window."""
    d = tmp_path_factory.mktemp("honest")
    for k, (subject, frames) in enumerate((("40", 360), ("41", 300), ("42", 140))):
        write_smpl_bvh(d / f"{subject}_01.bvh", smpl_motion(frames, fps=120, seed=k), fps=120)
    out = d / "ds"
    r = subprocess.run([sys.executable, "-m", "fip_bridge.cli", "dataset", "build", "--source",
                        *map(str, sorted(d.glob("*.bvh"))), "--out", str(out), "--mirror",
                        "--acc-smoothing", "1", "4", "--joint-map",
                        str(smpl_joint_map(d / "map.json")), "--workers", "1", "--quiet"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return out


@pytest.mark.slow
def test_a_built_dataset_keeps_each_performer_in_one_split(built):
    manifest = read_manifest(built)
    assert manifest["mirror"] is True and manifest["acc_smoothing"] == [1, 4]
    splits: dict[str, set] = defaultdict(set)
    clips: dict[str, set] = defaultdict(set)
    stencils = set()
    for seq in iter_sequences(built):
        splits[str(seq["seq_subject"])].add(seq["split"])
        clips[str(seq["seq_subject"])].add(str(seq["seq_clip"]))
        stencils.add(int(seq["seq_acc_n"]))
    assert all(len(s) == 1 for s in splits.values()), splits
    # a mirrored clip is a new sequence of the same performer
    assert set(clips) == {"cmu:40", "cmu:41", "cmu:42"}
    for subject, names in clips.items():
        assert names == {f"{subject[4:]}_01", f"{subject[4:]}_01~mirror"}, names
    assert stencils <= {1, 4}


def _split_with_short_clip(built) -> WindowData:
    for sp in ("train", "val", "test"):
        data = WindowData(built, sp, family_weights={})
        if int(data.lens.min()) < 200:
            return data
    raise AssertionError("no split holds the short clip")


@pytest.mark.slow
def test_windows_balance_families_and_use_short_clips(built):
    data = _split_with_short_clip(built)
    assert abs(float(data.weights.sum()) - 1) < 1e-9
    short = int(data.lens.argmin())
    w = data.windows(torch.tensor([short]), torch.tensor([0]), int(data.lens[short]) + 25)
    n = int(data.lens[short])
    assert w["mask"][0, :n].all() and not w["mask"][0, n:].any()
    assert torch.equal(w["x"][0, n:], w["x"][0, n - 1].expand(25, 5, 12))   # padded by holding
    draws = data.sample(4000, 200, torch.Generator().manual_seed(0))
    assert draws["mask"].shape == (4000, 200) and not draws["mask"].all()  # short clips drawn too
    assert parse_weights("cmu=0.5, bandai=0.3") == {"cmu": 0.5, "bandai": 0.3}
    for bad in ("cmu", "cmu=x", "cmu=-1", "cmu=0.8,bandai=0.5"):
        with pytest.raises(ValueError):
            parse_weights(bad)


@pytest.mark.slow
def test_family_weights_set_the_draw_shares(built):
    data = WindowData(built, "train", family_weights={})
    data.families = ["a" if i % 3 == 0 else "b" for i in range(len(data.families))]
    data.weights = data._sequence_weights({"a": 0.8})
    assert data.family_shares() == {"a": 0.8, "b": 0.2}


@pytest.mark.slow
def test_windows_carry_the_root_sensor_for_the_peer(built):
    """The TransPose peer's root sensor in a window is the stored sensors' (acceleration in
    the root frame, rotation in the world), and speed augmentation scales its acceleration
    as it scales FIP's (x speed^2)."""
    from fip_bridge.body.rotations import quat_to_matrix
    from fip_bridge.imu.normalization import root_sensor
    assert "root" not in WindowData(built, "train", family_weights={}).windows(
        torch.tensor([0]), torch.tensor([0]), 4)          # FIP's runs do not hold it
    data = WindowData(built, "train", family_weights={}, root=True)
    seq = next(iter_sequences(built, "train"))
    want = root_sensor(quat_to_matrix(torch.as_tensor(seq["imu_ori"])), torch.as_tensor(seq["imu_acc"]))
    w = data.windows(torch.tensor([0]), torch.tensor([3]), 10)
    assert w["root"].shape == (1, 10, 12) and torch.allclose(w["root"][0], want[3:13], atol=1e-6)
    fast = data.windows(torch.tensor([0]), torch.tensor([0]), 5, torch.tensor([2.0], dtype=torch.float64))
    assert torch.allclose(fast["root"][0, :, 3:], want[0:10:2, 3:], atol=1e-6)
    assert torch.allclose(fast["root"][0, :, :3], 4 * want[0:10:2, :3], atol=1e-5)
    assert torch.allclose(fast["x"][0, :, :, :3], 4 * data.x[0:10:2, :, :3], atol=1e-5)


@pytest.mark.slow
def test_realistic_sensors_differ_from_the_smoothed_ones(built):
    from fip_bridge.train.dataset import resynthesize
    seq = next(iter_sequences(built, "train"))
    r1, r4 = resynthesize(seq, 1), resynthesize(seq, 4)
    assert all(r1[k].shape == seq[k].shape for k in ("imu_ori", "imu_acc", "imu_norm"))
    n1, n4 = r1["imu_norm"], r4["imu_norm"]
    assert np.isfinite(n1).all()
    acc1, acc4 = n1[..., :3], n4[..., :3]
    assert np.abs(acc1 - acc4).max() > 1e-3          # accelerations differ...
    assert np.allclose(n1[..., 3:], n4[..., 3:])      # ...orientations do not
    assert np.abs(r1["imu_acc"] - r4["imu_acc"]).max() > 1e-3   # the raw ones too
    assert np.array_equal(resynthesize(seq, 1)["imu_norm"], n1)  # seeded


@pytest.mark.slow
@pytest.mark.skipif(not (MOCAP / "cmu-asfamc.tar.xz").is_file(), reason="open corpus missing")
def test_evaluate_held_out_performers_only():
    """``--performers test`` keeps only the held-out subject (CMU 03 of 02/03)."""
    r = subprocess.run([sys.executable, "-m", "fip_bridge.cli", "evaluate", "--checkpoint",
                        "default", "--source", str(MOCAP / "cmu-asfamc.tar.xz"), "--performers",
                        "test", "--acc-smoothing", "1", "--json", "--quiet", "--threads", "1"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    got = json.loads(r.stdout)
    assert 0 < got["sequences"] < 14 and got["evaluation_set"]["acc_smoothing"] == 1
    assert got["per_sequence_mean"]["SIP"] > 0 and np.isfinite(got["Pos"])


@pytest.mark.slow
@pytest.mark.skipif(not (MOCAP / "cmu-bvh.tar.xz").is_file(), reason="open corpus missing")
def test_evaluate_test_performers_keeps_subjects_the_corpus_never_had(tmp_path):
    """A CMU subject outside the corpus (as the hidden 05-07) is unseen, so ``--performers
    test`` keeps it; a training subject's take is left out."""
    with tarfile.open(MOCAP / "cmu-bvh.tar.xz") as t:
        text = t.extractfile("cmu-bvh/09/09_03.bvh").read()
    (tmp_path / "09_03.bvh").write_bytes(text)   # subject 09: trained on
    (tmp_path / "77_01.bvh").write_bytes(text)   # "subject 77": never in the corpus
    r = subprocess.run([sys.executable, "-m", "fip_bridge.cli", "evaluate", "--checkpoint",
                        "default", "--source", str(tmp_path), "--performers", "test", "--json",
                        "--quiet", "--threads", "1", "--runner", "onnx"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads(r.stdout)["sequences"] == 1
