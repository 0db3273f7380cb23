"""SMPL model files, AMASS motion and DIP-IMU recordings, on small files written here in
the real formats (npz / Python-2-style pickles of numpy arrays)."""

from __future__ import annotations

import math
import os
import pickle
import sys
import types

import numpy as np
import pytest
import torch

from fip_bridge.body import kinematics as K
from fip_bridge.body import rotations as R
from fip_bridge.body.joints import PARENTS
from fip_bridge.body.smpl import SmplModel, safe_pickle_load
from fip_bridge.motion.amass import load_amass
from fip_bridge.motion.retarget import canonical_tpose
from fip_bridge.train.dip import DIP_SENSORS, load_dip, read_dip
from fip_bridge.train.evaluate import source_sequences

TEMPLATE = (canonical_tpose() + torch.tensor([0.0, -0.25, 0.01], dtype=torch.float64)).numpy()


def smpl_arrays(joints: int = 24) -> dict[str, np.ndarray]:
    """A tiny SMPL-shaped model: two vertices per joint, the regressor averages each pair,
    and beta 0 scales the body by 10% per unit."""
    v = np.repeat(TEMPLATE, 2, axis=0) + np.tile([[0.01, 0, 0], [-0.01, 0, 0]], (24, 1))
    reg = np.zeros((24, 48))
    for j in range(24):
        reg[j, 2 * j: 2 * j + 2] = 0.5
    shapedirs = np.zeros((48, 3, 10))
    shapedirs[:, :, 0] = 0.1 * v
    parents = [2**32 - 1] + list(PARENTS[1:])  # the official files store the root's as uint32 -1
    kin = np.stack([np.array(parents, dtype=np.uint32), np.arange(24, dtype=np.uint32)])
    out = {"v_template": v, "shapedirs": shapedirs, "J_regressor": reg, "kintree_table": kin,
           "weights": np.repeat(np.eye(24), 2, axis=0), "posedirs": np.zeros((48, 3, 207))}
    if joints == 52:  # SMPL-H: more joints (children of the wrists) in the regressor
        extra = 28
        out["J_regressor"] = np.concatenate((reg, np.tile(reg[20:21], (extra, 1))))
        out["kintree_table"] = np.concatenate((kin[:, :22], np.stack(
            [np.array([20] + [22] * (joints - 23), dtype=np.uint32), np.arange(22, joints, dtype=np.uint32)])), 1)
        out["weights"] = np.concatenate((out["weights"], np.zeros((48, extra))), 1)
    return out


@pytest.fixture
def smpl_npz(tmp_path):
    p = tmp_path / "SMPL_NEUTRAL.npz"
    np.savez(p, **smpl_arrays())
    return p


def test_smpl_npz_gives_rest_joints_from_betas(smpl_npz, tmp_path):
    m = SmplModel.load(smpl_npz)
    assert np.allclose(m.rest_joints().numpy(), TEMPLATE)
    assert np.allclose(m.rest_joints([1.0]).numpy(), 1.1 * TEMPLATE)
    h = tmp_path / "SMPLH_male.npz"
    np.savez(h, **smpl_arrays(52))
    hj = SmplModel.load(h).rest_joints().numpy()
    assert np.allclose(hj[:22], TEMPLATE[:22])
    assert np.allclose(hj[22], TEMPLATE[20] + 0.35 * (TEMPLATE[20] - TEMPLATE[18]))
    bad = smpl_arrays()
    bad["kintree_table"][0, 4] = 3
    np.savez(tmp_path / "bad.npz", **bad)
    with pytest.raises(ValueError, match="tree"):
        SmplModel.load(tmp_path / "bad.npz")


class _Ch:  # stands for chumpy.ch.Ch, as the official SMPL .pkl files hold them
    pass


def test_smpl_pkl_with_chumpy_and_sparse_is_read_as_arrays(tmp_path, monkeypatch):
    sparse = pytest.importorskip("scipy.sparse")
    mod, pkg = types.ModuleType("chumpy.ch"), types.ModuleType("chumpy")
    _Ch.__module__, _Ch.__qualname__, mod.Ch, pkg.ch = "chumpy.ch", "Ch", _Ch, mod
    monkeypatch.setitem(sys.modules, "chumpy", pkg)
    monkeypatch.setitem(sys.modules, "chumpy.ch", mod)
    a = smpl_arrays()
    ch = _Ch()
    ch.x = a["shapedirs"]
    blob = dict(a, shapedirs=ch, J_regressor=sparse.csc_matrix(a["J_regressor"]),
                bs_style="lbs")
    p = tmp_path / "basicModel_neutral.pkl"
    p.write_bytes(pickle.dumps(blob, protocol=2))
    m = SmplModel.load(p)
    assert np.array_equal(m.J_regressor, a["J_regressor"]) and np.array_equal(m.shapedirs, a["shapedirs"])
    assert np.allclose(m.rest_joints([1.0]).numpy(), 1.1 * TEMPLATE)


class _Evil:
    def __init__(self, target):
        self.target = target

    def __reduce__(self):
        return (os.system, (f"touch {self.target}",))


def test_a_pickle_that_names_code_is_refused(tmp_path):
    marker = tmp_path / "pwned"
    p = tmp_path / "s_01" / "evil.pkl"
    p.parent.mkdir()
    p.write_bytes(pickle.dumps({"imu_ori": _Evil(marker)}, protocol=2))
    with pytest.raises(ValueError, match="refused.*system"):
        load_dip(p)
    with pytest.raises(ValueError, match="refused"):
        safe_pickle_load(pickle.dumps(np.load, protocol=2))
    with pytest.raises(ValueError, match="refused"):
        SmplModel.load(p)
    assert not marker.exists()


def _amass(path, frames=8, fps=120.0, width=156, gender="male"):
    poses = np.zeros((frames, width))
    poses[:, 0] = math.pi / 2                          # root: stands the Y-up body up in Z-up
    poses[:, 18 * 3 + 1] = math.pi / 2                 # left elbow: 90 deg about its +Y
    trans = np.tile([1.0, 2.0, 0.3], (frames, 1))
    trans[:, 1] += np.arange(frames) * 0.01            # walks along AMASS's +Y
    np.savez(path, poses=poses, trans=trans, betas=np.zeros(16), gender=np.array(gender),
             mocap_framerate=np.array(fps))


def test_amass_clip_has_the_known_joint_positions(smpl_npz, tmp_path):
    p = tmp_path / "ACCAD" / "Male1" / "walk_poses.npz"
    p.parent.mkdir(parents=True)
    _amass(p)
    clip = load_amass(p, SmplModel.load(smpl_npz))
    assert clip.fps == 120.0 and clip.name == "Male1/walk_poses"
    assert clip.meta["corpus"] == "amass" and clip.meta["sex"] == 0.0
    assert torch.allclose(clip.local_rot[:, 0], torch.eye(3).expand(8, 3, 3), atol=1e-6)  # upright
    _, pos = K.forward_kinematics(clip.local_rot.double(), clip.rest_joints.double(),
                                  clip.root_pos.double())
    j0 = TEMPLATE[0]
    # pelvis = A (trans + J0), A: (x, y, z) -> (x, z, -y)
    want_root = np.stack([1.0 + j0[0] + 0 * np.arange(8), 0.3 + j0[2] + 0 * np.arange(8),
                          -(2.0 + np.arange(8) * 0.01 + j0[1])], -1)
    assert np.allclose(pos[:, 0].numpy(), want_root, atol=1e-6)
    ry = R.axis_angle_to_matrix(torch.tensor([0.0, math.pi / 2, 0.0], dtype=torch.float64)).numpy()
    wrist = want_root[0] + (TEMPLATE[18] - j0) + ry @ (TEMPLATE[20] - TEMPLATE[18])
    assert np.allclose(pos[0, 20].numpy(), wrist, atol=1e-5)
    assert np.allclose(pos[0, 17].numpy(), want_root[0] + TEMPLATE[17] - j0, atol=1e-5)


def test_amass_flows_into_the_evaluation_set(smpl_npz, tmp_path):
    p = tmp_path / "CMU" / "01" / "01_01_poses.npz"
    p.parent.mkdir(parents=True)
    _amass(p, frames=120, gender="female")
    seqs = list(source_sequences([tmp_path / "CMU"], smpl_model=str(smpl_npz)))
    assert len(seqs) == 1 and seqs[0].corpus == "amass" and len(seqs[0]) == 60  # 120 -> 60 Hz
    assert seqs[0].measurements[0] == 1.0  # the file's gender
    with pytest.raises(ValueError, match="smpl-model"):
        list(source_sequences([p]))
    np.savez(tmp_path / "nofps.npz", poses=np.zeros((4, 72)), trans=np.zeros((4, 3)))
    with pytest.raises(ValueError, match="framerate"):
        load_amass(tmp_path / "nofps.npz", SmplModel.load(smpl_npz))


def _dip(path, frames=40, gap=None):
    g = np.random.default_rng(0)
    ori = np.tile(np.eye(3), (frames, 17, 1, 1))
    ori[:, 2] = R.axis_angle_to_matrix(torch.tensor([0.0, 0.7, 0.0], dtype=torch.float64)).numpy()
    acc = np.tile(np.arange(17, dtype=np.float64)[:, None], (frames, 1, 3))
    gt = 0.3 * g.standard_normal((frames, 72))
    ori[10, 7] = np.nan                     # a one-frame dropout of the left forearm
    acc[5:30, 5] = np.nan                   # a long one on a sensor FIP does not use
    if gap is not None:
        acc[gap, 11] = np.nan               # too long to fill on the left shin
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(pickle.dumps({"imu_ori": ori, "imu_acc": acc, "gt": gt}, protocol=2))
    return ori, acc, gt


def test_dip_recording_gives_an_evaluation_sequence_with_real_sensors(tmp_path):
    p = tmp_path / "s_09" / "01.pkl"
    ori, acc, gt = _dip(p)
    d = read_dip(p)
    assert d["acc"].shape == (40, 6, 3) and np.array_equal(d["acc"][0, :, 0], DIP_SENSORS)
    s = load_dip(p)
    assert len(s) == 40 - 12 and s.corpus == "dip-imu" and s.name == "s_09/01"
    root = torch.from_numpy(ori[6, 2])
    # non-root sensor i: R_root^T (a_i - a_pelvis) / 30; the left forearm is DIP sensor 7
    want = root.T @ torch.full((3,), 7.0 - 2.0, dtype=torch.float64) / 30
    assert torch.allclose(s.imu_norm[0, 0, :3].double(), want, atol=1e-6)
    assert torch.allclose(s.imu_norm[4, 0, 3:].double(), root.T.reshape(-1), atol=1e-6)  # frame 10 filled
    assert torch.allclose(s.gt_local.double(), R.axis_angle_to_matrix(
        torch.from_numpy(gt[6:-6].reshape(-1, 24, 3))), atol=1e-6)
    assert torch.isfinite(s.imu_norm).all()
    bad = tmp_path / "s_10" / "02.pkl"
    _dip(bad, gap=slice(10, 25))
    with pytest.raises(ValueError, match="NaN"):
        load_dip(bad)
    skipped = []
    seqs = list(source_sequences([tmp_path], on_error=lambda f, e: skipped.append(f)))
    assert [x.name for x in seqs] == ["s_09/01"] and skipped == [str(bad)]


@pytest.mark.slow
def test_amass_flows_into_a_training_dataset(smpl_npz, tmp_path):
    from fip_bridge.train.dataset import build_dataset
    from fip_bridge.train.shards import iter_sequences
    p = tmp_path / "CMU" / "02" / "02_01_poses.npz"
    p.parent.mkdir(parents=True)
    _amass(p, frames=240, gender="female")
    summary = build_dataset([p], tmp_path / "ds", bodies=1, seed=0, workers=1, progress=False,
                            smpl_model=str(smpl_npz))
    assert summary["clips"] == 1 and not summary["skipped"]
    seqs = list(iter_sequences(tmp_path / "ds"))
    assert len(seqs) == 2 and {str(s["seq_corpus"]) for s in seqs} == {"amass"}
    own = next(s for s in seqs if int(s["seq_body"]) == -1)
    assert own["measurements"][0] == 1.0 and len(own["imu_norm"]) == 120
