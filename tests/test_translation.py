"""Gait-based root translation on synthetic gaits with a known path, and its evaluation."""

import json
import math

import numpy as np
import pytest
import torch

from fip_bridge.body import rotations as R
from fip_bridge.body.joints import POSITION_JOINTS
from fip_bridge.body.shapes import default_table, skeleton_h0
from fip_bridge.motion.translation import GaitTranslator, leg_length
from fip_bridge.train.shards import FRAME_KEYS, ShardWriter, iter_sequences
from fip_bridge.train.translation_eval import evaluate_translation, ground_truth_inputs

FPS = 60
REST = default_table().rest_joints[0].double().numpy()  # T-pose, feet on y = 0
ANKLE_Y = REST[7, 1]
PELVIS_Y = REST[0, 1]


def yaw(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def walk(steps=8, stride=0.6, step_s=0.5, double_s=0.1, heading=0.4, lift=0.08, seed=0):
    """A straight walk in world coordinates: the root glides forward at stride / step_s
    and each foot, in turn, swings over one step of ``2 * stride`` (the first: ``stride``)
    while the other stays planted. Returns (joint positions (F, 24, 3) world, root
    rotations (F, 3, 3), root path length in metres)."""
    rng = np.random.default_rng(seed)
    fwd, left = yaw(heading) @ [0, 0, 1.0], yaw(heading) @ [1.0, 0, 0]
    n_step = int(round(step_s * FPS))
    n_double = int(round(double_s * FPS))
    feet = np.array([[0.0], [0.0]])  # forward position of each foot (L, R)
    side = np.array([REST[7, 0], REST[8, 0]])
    frames_l, frames_r = [], []
    for k in range(steps):
        moving = 1 - k % 2  # the right foot steps first
        start = feet[moving, 0]
        goal = start + (stride if k == 0 else 2 * stride)
        for f in range(n_step):
            u = max(0.0, (f - n_double) / (n_step - n_double))  # swing progress, 0 in double support
            s = 0.5 - 0.5 * math.cos(math.pi * u)
            pos = feet[:, 0].copy()
            pos[moving] = start + (goal - start) * s
            h = np.zeros(2)
            h[moving] = lift * math.sin(math.pi * u)
            frames_l.append((pos[0], h[0]))
            frames_r.append((pos[1], h[1]))
        feet[moving, 0] = goal
    n = len(frames_l)
    t = np.arange(n)
    speed = stride / n_step  # metres per frame
    root_fwd = speed * t
    world = np.zeros((n, 24, 3))
    root_rot = np.zeros((n, 3, 3))
    for i in range(n):
        wobble = R.axis_angle_to_matrix(torch.tensor(rng.normal(0, 0.03, 3))).numpy()
        rot = yaw(heading) @ wobble
        root = fwd * root_fwd[i] + np.array([0, PELVIS_Y + 0.01 * math.sin(i / 5), 0])
        rest_world = root + (REST - REST[0]) @ rot.T  # upper body rigid on the root
        world[i] = rest_world
        for j, (fp, h) in zip((7, 8), (frames_l[i], frames_r[i])):
            world[i, j] = fwd * fp + left * side[j - 7] + np.array([0, ANKLE_Y + h, 0])
        for hip, knee, ankle in ((1, 4, 7), (2, 5, 8)):  # knees halfway, for completeness
            world[i, knee] = 0.5 * (world[i, hip] + world[i, ankle]) + 0.05 * fwd
        root_rot[i] = rot
    return world, root_rot, float(root_fwd[-1])


def root_frame(world, root_rot):
    rel = world - world[:, :1]
    return np.einsum("fji,fkj->fki", root_rot, rel)  # R^T (p - p_root)


def run(tr, world, root_rot, rows=POSITION_JOINTS, acc=None):
    joints = root_frame(world, root_rot)[:, list(rows)]
    out = np.array([tr.step(joints[i], root_rot[i], None if acc is None else acc[i])
                    for i in range(len(joints))])
    return out


def test_walk_gives_the_known_distance_and_direction():
    world, rot, dist = walk(heading=0.4)
    tr = GaitTranslator(REST)
    path = run(tr, world, rot)
    moved = path[-1] - path[0]
    true = world[-1, 0] - world[0, 0]
    horizontal = math.hypot(moved[0], moved[2])
    assert dist == pytest.approx(8 * 0.6, rel=0.01)
    assert horizontal == pytest.approx(dist, rel=0.03)
    err = np.hypot(moved[0] - true[0], moved[2] - true[2])
    assert err < 0.03 * dist, (moved, true)
    # the planted foot stays where it is: world ankle speed in single support
    assert tr.contact.max() > 0.5


def test_walk_with_ankle_accelerations_and_24_joint_input_agree():
    world, rot, dist = walk(heading=-1.2, seed=3)
    acc = np.gradient(np.gradient(world[:, [7, 8]], axis=0), axis=0) * FPS ** 2
    a = run(GaitTranslator(REST), world, rot, acc=acc)
    b = run(GaitTranslator(REST), world, rot, rows=range(24), acc=acc)
    np.testing.assert_allclose(a, b, atol=1e-9)
    true = world[-1, 0] - world[0, 0]
    assert np.hypot(*(a[-1] - a[0] - true)[[0, 2]]) < 0.03 * dist


def test_noisy_walk_stays_within_a_few_percent():
    world, rot, dist = walk(steps=12, heading=2.0, seed=5)
    noisy = world + np.random.default_rng(1).normal(0, 0.002, world.shape)  # 2 mm jitter
    path = run(GaitTranslator(REST), noisy, rot)
    true = world[-1, 0] - world[0, 0]
    assert np.hypot(*(path[-1] - path[0] - true)[[0, 2]]) < 0.05 * dist


def test_standing_still_gives_zero_drift():
    n = 600
    world = np.repeat(REST[None].copy(), n, axis=0)
    rot = np.repeat(np.eye(3)[None], n, axis=0)
    t = np.arange(n)
    # the upper body sways and bobs over planted feet; the root returns to the start
    sway = np.stack((0.03 * np.sin(2 * np.pi * t / 120), -0.02 * (1 - np.cos(2 * np.pi * t / 60)),
                     0.02 * np.sin(2 * np.pi * t / 200)), -1)
    sway[-1] = 0
    moving = [j for j in range(24) if j not in (7, 8, 10, 11)]
    world[:, moving] += sway[:, None]
    tr = GaitTranslator(REST)
    path = run(tr, world, rot)
    true = world[:, 0] - world[0, 0]
    np.testing.assert_allclose(path[:, [0, 2]] - path[0, [0, 2]], true[:, [0, 2]], atol=1e-6)
    assert abs(path[-1, 0] - path[0, 0]) < 1e-6 and abs(path[-1, 2] - path[0, 2]) < 1e-6


def test_starts_on_the_floor_and_the_floor_clamp_holds():
    tr = GaitTranslator(REST)
    rng = np.random.default_rng(0)
    rest_rf = (REST - REST[0])[list(POSITION_JOINTS)]
    first = tr.step(rest_rf, np.eye(3))
    assert first[[0, 2]].tolist() == [0.0, 0.0]
    assert tr.feet[:, 1].min() == pytest.approx(tr.ankle_height, abs=1e-12)
    # jittery predictions, legs stretching and folding: the lowest ankle never sinks
    lowest = []
    for i in range(600):
        j = rest_rf.copy()
        j[[6, 7]] += rng.normal(0, 0.03, (2, 3)) + [0, 0.1 * math.sin(i / 7), 0]
        tr.step(j, R.axis_angle_to_matrix(torch.tensor(rng.normal(0, 0.2, 3))).numpy())
        lowest.append(tr.feet[:, 1].min())
    assert min(lowest) >= tr.ankle_height - 1e-9
    # and a planted body neither floats off nor slides away after the burst
    for k in range(120):
        tr.step(rest_rf, np.eye(3))
        if k == 5:
            settled = tr.position.copy()
    assert tr.feet[:, 1].min() == pytest.approx(tr.ankle_height, abs=1e-3)
    np.testing.assert_allclose(tr.position[[0, 2]], settled[[0, 2]], atol=1e-9)


def test_crouch_keeps_the_feet_on_the_floor():
    n = 240
    t = np.arange(n)
    world = np.repeat(REST[None].copy(), n, axis=0)
    drop = 0.25 * (1 - np.cos(2 * np.pi * t / n)) / 2
    moving = [j for j in range(24) if j not in (7, 8, 10, 11)]
    world[:, moving, 1] -= drop[:, None]
    rot = np.repeat(np.eye(3)[None], n, axis=0)
    tr = GaitTranslator(REST)
    path = run(tr, world, rot)
    np.testing.assert_allclose(path[:, 1] - path[0, 1], -drop, atol=1e-6)


def test_bad_input_is_held_and_shapes_are_checked():
    tr = GaitTranslator(skeleton_h0(torch.as_tensor(REST)))
    assert tr.leg == pytest.approx(leg_length(REST), abs=1e-6)
    rest_rf = (REST - REST[0])[list(POSITION_JOINTS)]
    p0 = tr.step(rest_rf, np.eye(3))
    bad = rest_rf.copy()
    bad[6, 0] = np.nan
    assert np.array_equal(tr.step(bad, np.eye(3)), p0) and tr.rejected == 1
    with pytest.raises(ValueError):
        tr.step(np.zeros((5, 3)), np.eye(3))
    tr.reset(position=(1.0, 0.0, 2.0))
    p = tr.step(rest_rf, np.eye(3))
    assert p[[0, 2]].tolist() == [1.0, 2.0]


def _write_dataset(folder, clips):
    """A one-shard test split of synthetic clips, in the dataset format."""
    folder.mkdir()
    writer = ShardWriter(folder, "synthetic", shard_frames=10 ** 9)
    for k, (world, rot) in enumerate(clips):
        n = len(world)
        q = R.matrix_to_quat(torch.from_numpy(rot)).numpy()
        seq = {"seq_clip": f"clip{k}", "seq_subject": "s", "seq_corpus": "synthetic",
               "seq_licence": "test", "seq_body": -1, "measurements": np.zeros(4),
               "skeleton": skeleton_h0(torch.as_tensor(REST)).numpy(), "rest_joints": REST,
               "joint_pos": world, "global_rot": np.repeat(q[:, None], 24, 1),
               "imu_ori": np.tile([1.0, 0, 0, 0], (n, 6, 1)), "imu_acc": np.zeros((n, 6, 3)),
               "imu_norm": np.zeros((n, 5, 12)), "local_rot": np.tile([1.0, 0, 0, 0], (n, 24, 1))}
        assert set(FRAME_KEYS) <= set(seq)
        writer.add(seq)
    writer.flush()
    (folder / "manifest.json").write_text(json.dumps({"shards": {"test": writer.files}}))


def test_evaluation_reports_drift_and_skating_against_the_zero_baseline(tmp_path):
    walks = [walk(heading=h, seed=i)[:2] for i, h in enumerate((0.0, 1.0, -2.0))]
    n = 300
    still = (np.repeat(REST[None], n, 0), np.repeat(np.eye(3)[None], n, 0))
    _write_dataset(tmp_path / "ds", walks + [still])
    r = evaluate_translation(tmp_path / "ds", "test")
    assert (r["sequences"], r["walking_sequences"], r["standing_sequences"]) == (4, 3, 1)
    assert r["metres_walked"] == pytest.approx(3 * 8 * 0.6, rel=0.05)
    assert r["drift_final_per_m"] < 0.03
    assert r["zero_drift_final_per_m"] > 0.95  # a straight walk: error = distance
    assert r["standing_drift_final_cm"] < 1e-3
    assert r["skate_cm_s"] < 1.0 < 20 < r["zero_skate_cm_s"]
    assert r["walk_pace"]["sequences"] == 3 and r["run_pace"]["sequences"] == 0  # 1.2 m/s
    assert r["walk_pace"]["drift_final_per_m"] == pytest.approx(r["drift_final_per_m"])
    # a predictor that freezes the legs (and the root's turn) gets the baseline's drift
    frozen = lambda seq: (np.repeat((REST - REST[0])[None, list(POSITION_JOINTS)], len(seq["joint_pos"]), 0),
                          np.repeat(np.eye(3)[None], len(seq["joint_pos"]), 0))
    r2 = evaluate_translation(tmp_path / "ds", "test", max_sequences=3, predict=frozen)
    assert r2["sequences"] == 3
    assert r2["drift_final_per_m"] == pytest.approx(r2["zero_drift_final_per_m"], abs=1e-9)
    # a predictor handing back the ground truth (joints only) reproduces the default run
    r3 = evaluate_translation(tmp_path / "ds", "test", predict=lambda seq: ground_truth_inputs(seq)[0])
    assert r3["drift_final_per_m"] == pytest.approx(r["drift_final_per_m"], abs=1e-12)


def test_a_trained_models_predictions_drive_the_evaluation(tmp_path):
    from fip_bridge.model import FIP, save_checkpoint
    from fip_bridge.train.translation_eval import model_predictor
    torch.manual_seed(0)
    save_checkpoint(tmp_path / "m.pt", FIP().eval(), {})
    walks = [walk(heading=0.0, seed=0)[:2]]
    _write_dataset(tmp_path / "ds", walks)
    predict = model_predictor(str(tmp_path / "m.pt"))
    seq = next(iter_sequences(tmp_path / "ds", "test"))
    joints, root = predict(seq)
    assert joints.shape == (len(seq["joint_pos"]), 19, 3) and root.shape[1:] == (3, 3)
    r = evaluate_translation(tmp_path / "ds", "test", predict=predict)
    assert r["sequences"] == 1 and np.isfinite(r["drift_final_per_m"])
