"""``fip-bridge dataset build`` / ``inspect`` end to end, as a user runs them."""

import json
import subprocess
import sys
import tarfile

import numpy as np
import pytest
import torch

from fip_bridge.body import rotations as R
from fip_bridge.body.kinematics import forward_kinematics
from fip_bridge.train.dataset import assign_splits, build_dataset
from fip_bridge.train.shards import iter_sequences

from motion_fixtures import MOCAP, smpl_joint_map, smpl_motion, write_smpl_bvh


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    """A .tar.xz of five subjects' clips (CMU-style names) plus one truncated file."""
    d = tmp_path_factory.mktemp("src")
    for k, subject in enumerate(("20", "21", "22", "23", "24")):
        write_smpl_bvh(d / f"{subject}_01.bvh", smpl_motion(240, fps=120, seed=k), fps=120,
                       root_speed=1.2)
    good = (d / "20_01.bvh").read_text().splitlines()
    (d / "25_01.bvh").write_text("\n".join(good[:-30]) + "\n")  # truncated
    tar = d / "clips.tar.xz"
    with tarfile.open(tar, "w:xz") as tf:
        for f in sorted(d.glob("*.bvh")):
            tf.add(f, arcname=f"clips/{f.name[:2]}/{f.name}")
    return tar, smpl_joint_map(d / "map.json")


@pytest.mark.slow
def test_build_writes_shards_splits_by_subject_and_lists_what_it_skipped(archive, tmp_path):
    tar, jmap = archive
    out = tmp_path / "ds"
    summary = build_dataset([tar], out, bodies=2, seed=1, joint_map=str(jmap), workers=1,
                            progress=False)
    assert summary["clips"] == 5
    assert [s["file"] for s in summary["skipped"]] == [f"{tar}::clips/25/25_01.bvh"]
    assert "25_01.bvh:" in summary["skipped"][0]["error"]  # names the file (and line)
    assert not list(out.glob("*.tmp*")), "no half-written shard"
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["skipped"] == summary["skipped"]
    seqs = list(iter_sequences(out))
    assert len(seqs) == 5 * 3  # each clip with its own skeleton and two table bodies
    split_of = {}
    for s in seqs:
        split_of.setdefault(str(s["seq_subject"]), set()).add(s["split"])
        n = len(s["imu_acc"])
        assert n == 120  # 240 frames at 120 Hz -> 60 Hz
        assert s["imu_ori"].shape == (n, 6, 4) and s["imu_norm"].shape == (n, 5, 12)
        assert s["local_rot"].shape == (n, 24, 4) and s["joint_pos"].shape == (n, 24, 3)
        assert np.allclose(np.linalg.norm(s["imu_ori"], axis=-1), 1, atol=1e-5)
        assert np.isfinite(s["imu_acc"]).all()
        # joint positions are forward kinematics of the stored rotations on the stored body
        rot = R.quat_to_matrix(torch.as_tensor(s["local_rot"]).double())
        rest = torch.as_tensor(s["rest_joints"]).double()
        _, pos = forward_kinematics(rot, rest - rest[0], torch.as_tensor(s["joint_pos"][:, 0]).double())
        assert np.allclose(pos.numpy(), s["joint_pos"], atol=1e-4)
        # the pelvis moves forward at the clip's speed, scaled with the body's legs
        speed = (s["joint_pos"][-1, 0, 2] - s["joint_pos"][0, 0, 2]) / ((n - 1) / 60)
        assert 0.8 < speed < 1.8
    assert all(len(v) == 1 for v in split_of.values()), split_of  # a subject in one split only
    assert {"train", "test"} <= {sp for v in split_of.values() for sp in v}
    # bodies differ, the subject's own skeleton is body -1
    assert sorted({int(s["seq_body"]) for s in seqs})[0] == -1
    assert len({tuple(np.round(s["measurements"], 4)) for s in seqs}) > 5


@pytest.mark.slow
def test_build_is_seeded_and_inspect_reports_sanity(archive, tmp_path):
    tar, jmap = archive
    a = build_dataset([tar], tmp_path / "a", bodies=1, seed=5, joint_map=str(jmap), workers=1,
                      progress=False)
    b = build_dataset([tar], tmp_path / "b", bodies=1, seed=5, joint_map=str(jmap), workers=2,
                      progress=False)
    sa, sb = list(iter_sequences(tmp_path / "a")), list(iter_sequences(tmp_path / "b"))
    assert a["sequences_frames"] == b["sequences_frames"]
    assert all(np.array_equal(x["imu_acc"], y["imu_acc"]) for x, y in zip(sa, sb))
    r = subprocess.run([sys.executable, "-m", "fip_bridge.cli", "dataset", "inspect",
                        str(tmp_path / "a"), "--json"], capture_output=True, text=True, check=True)
    rep = json.loads(r.stdout)
    assert rep["clips"] == 5 and rep["nan_count"] == 0 and rep["frames"] == a["sequences_frames"]
    assert rep["hours"] == pytest.approx(rep["frames"] / 60 / 3600, abs=1e-3)
    p = rep["acc_magnitude_percentiles"]
    assert 0 < p["p50"] < p["p99"] < 200  # gravity-free m/s^2 of walk-like motion


def test_assign_splits_keeps_families_apart_and_fills_fractions():
    groups = {f"cmu:{i:02d}": 100 for i in range(20)}
    groups.update({f"bandai:{s}": 1000 for s in "abcdefg"})
    sp = assign_splits(groups, seed=0, holdout={})
    for fam, total in (("cmu", 2000), ("bandai", 7000)):
        test = sum(groups[g] for g in groups if g.startswith(fam) and sp[g] == "test")
        assert 0.12 * total <= test <= 0.12 * total + max(groups[g] for g in groups if g.startswith(fam))
        assert any(sp[g] == "train" for g in groups if g.startswith(fam))
    assert assign_splits({"solo:1": 10}, 0) == {"solo:1": "train"}


def test_holdout_performers_go_whole_to_their_split():
    """The honest split: named performers are held out, the rest of their family trains,
    families the holdout does not name still split by fraction."""
    groups = {f"cmu:{i:02d}": 100 for i in range(2, 17)}
    groups.update({"cmu:salsa": 500, "cmu:indian": 300, "reactidle:001": 50, "reactidle:002": 50})
    groups.update({f"bandai:{s}": 1000 for s in "abcdefg"})
    sp = assign_splits(groups, seed=0)
    assert sp["cmu:03"] == sp["cmu:14"] == sp["cmu:salsa"] == sp["reactidle:001"] == "test"
    assert sp["cmu:10"] == sp["cmu:16"] == "val"
    assert sp["cmu:02"] == sp["cmu:indian"] == sp["reactidle:002"] == "train"
    assert sum(sp[f"bandai:{s}"] == "test" for s in "abcdefg") >= 1


@pytest.mark.slow
def test_cli_build_reports_a_bad_source_clearly(tmp_path):
    r = subprocess.run([sys.executable, "-m", "fip_bridge.cli", "dataset", "build", "--source",
                        str(tmp_path / "missing.bvh"), "--out", str(tmp_path / "o"), "--quiet"],
                       capture_output=True, text=True)
    assert r.returncode != 0 and "missing.bvh" in r.stderr


@pytest.mark.slow
@pytest.mark.skipif(not MOCAP.is_dir(), reason=f"open mocap corpus not at {MOCAP}")
def test_build_on_real_cmu_asfamc_clips(tmp_path):
    s = build_dataset([MOCAP / "cmu-asfamc.tar.xz"], tmp_path / "r", bodies=1, workers=2,
                      progress=False, limit=3)
    assert s["clips"] == 3 and not s["skipped"]
    f = s["fidelity"]["cmu-asfamc"]
    assert f["pos_mean_m"] < 0.02


@pytest.mark.slow
@pytest.mark.skipif(not MOCAP.is_dir(), reason=f"open mocap corpus not at {MOCAP}")
def test_motion_check_command():
    r = subprocess.run([sys.executable, "-m", "fip_bridge.cli", "motion", "check", "--source",
                        str(MOCAP / "cmu-asfamc.tar.xz"), "--limit", "2", "--json"],
                       capture_output=True, text=True, check=True)
    rep = json.loads(r.stdout)["corpora"]["cmu-asfamc"]
    assert rep["clips"] == 2 and rep["pos_mean_mm"] < 20
    for h, arm, leg in rep["subject_height_arm_leg_m"].values():
        assert 1.5 < h < 2.0 and 0.4 < arm < 0.7 and 0.7 < leg < 1.0
