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


# -- ContactTranslator: the shanks' stillness and the pelvis through flight -----------------

from fip_bridge.motion.translation import ContactTranslator  # noqa: E402


def _sensors(world, spin=None):
    """Synthetic sensors of a world-coordinate clip: shank and pelvis gravity-free
    accelerations (second differences) and shank quaternions turning at ``spin`` (F, 2)
    rad/s about x (zero: still)."""
    acc = np.gradient(np.gradient(world, axis=0), axis=0) * FPS ** 2
    n = len(world)
    angle = np.zeros((n, 2)) if spin is None else np.cumsum(spin, axis=0) / FPS
    quat = np.stack((np.cos(angle / 2), np.sin(angle / 2), 0 * angle, 0 * angle), -1)
    return acc[:, [7, 8]], quat, acc[:, 0]


def run_contact(tr, world, rot, spin=None):
    joints = root_frame(world, rot)[:, list(POSITION_JOINTS)]
    shank_acc, quat, pelvis = _sensors(world, spin)
    path, feet = [], []
    for i in range(len(world)):
        path.append(tr.step(joints[i], rot[i], shank_acc[i], shank_quat=quat[i], pelvis_acc=pelvis[i]))
        feet.append(tr.feet.copy())
    return np.array(path), np.array(feet)


def run_with_flights(strides=12, speed=3.0, stance=15, flight=9, lift=0.12, ramp_s=1.0):
    """A run in +z, speeding up from rest to ``speed`` over ``ramp_s`` (a run starts from a
    stand): each foot is planted for ``stance`` frames (the root passing over it), then
    airborne (swinging forward to its next footfall) while the root flies ``flight`` frames
    ballistically (the pelvis reads -g), lands, and the other foot stands. Returns (world
    joints (F, 24, 3), root rotations, planted (F, 2), shank spin (F, 2) rad/s)."""
    half = stance + flight
    n = strides * half + stance
    t = np.arange(n)
    v = speed * np.minimum(1.0, t / (ramp_s * FPS))
    root = np.zeros((n, 3))
    root[:, 2] = np.concatenate(([0.0], np.cumsum(v[1:]) / FPS))
    root[:, 1] = PELVIS_Y
    phase = t % half
    air = phase >= stance
    tau = (phase - stance) / FPS
    vy0 = 9.81 * flight / FPS / 2
    root[air, 1] += vy0 * tau[air] - 0.5 * 9.81 * tau[air] ** 2
    world = np.repeat(REST[None] - REST[0], n, axis=0) + root[:, None]
    planted, spin = np.zeros((n, 2), bool), np.zeros((n, 2))
    for foot, j in ((0, 7), (1, 8)):
        starts = list(range(foot * half, n, 2 * half))
        spots = [root[min(s + stance // 2, n - 1), 2] for s in starts]   # its footfalls
        x = REST[j, 0]
        prev_end, prev_off = 0, 0.0   # before its first footfall: from beside the root
        for s, z in zip(starts + [n], spots + [None]):
            for i in range(prev_end, min(s, n)):          # airborne until this footfall
                u = (i - prev_end) / max(1, s - prev_end)
                nxt = prev_off if z is None else z - root[min(s, n - 1), 2]
                off = prev_off + (nxt - prev_off) * (0.5 - 0.5 * math.cos(math.pi * u))
                world[i, j] = root[i] + [x, ANKLE_Y - PELVIS_Y + lift * math.sin(math.pi * u), off]
                spin[i, foot] = 6.0
            if z is None:
                break
            e = min(s + stance, n)
            world[s:e, j] = [x, ANKLE_Y, z]
            planted[s:e, foot] = True
            prev_end, prev_off = e, z - root[e - 1, 2]
    for hip, knee, ankle in ((1, 4, 7), (2, 5, 8)):
        world[:, knee] = 0.5 * (world[:, hip] + world[:, ankle])
    return world, np.repeat(np.eye(3)[None], n, 0), planted, spin


def test_contact_planted_foot_does_not_skate_while_walking():
    world, rot, dist = walk(steps=10, heading=0.7, seed=2)
    true = world[-1, 0] - world[0, 0]
    feet_w = world[:, [7, 8]]
    planted = np.linalg.norm(np.diff(feet_w, axis=0), axis=-1) < 1e-9   # (F-1, 2)
    path, feet = run_contact(ContactTranslator(REST), world, rot)
    speed = np.linalg.norm(np.diff(feet, axis=0)[..., [0, 2]], axis=-1) * FPS
    assert planted.sum() > 0.4 * planted.size
    assert speed[planted].mean() < 0.005, speed[planted].mean()   # m/s: no skating
    assert np.hypot(*(path[-1] - path[0] - true)[[0, 2]]) < 0.03 * dist


def test_contact_carries_the_root_through_flight_phases():
    """A run whose flights the gait step cannot see (the feet, rigid to the root, look
    planted): the pelvis's free fall carries the root on, at the stance velocity."""
    world, rot, planted, spin = run_with_flights()
    true = world[:, 0] - world[0, 0]
    flying = ~planted.any(1)
    assert flying.sum() > 100
    path, feet = run_contact(ContactTranslator(REST), world, rot, spin)
    moved = path - path[0]
    gait = run(GaitTranslator(REST), world, rot)
    gait = gait - gait[0]
    fly = flying[1:]
    # in the air the root keeps going forward (the gait step stops or slides back)
    assert np.median(np.diff(moved[:, 2])[fly]) * FPS > 1.0
    assert np.median(np.diff(gait[:, 2])[fly]) * FPS < 0.5
    assert moved[-1, 2] > 1.5 * gait[-1, 2] and moved[-1, 2] < 1.05 * true[-1, 2]
    # the planted foot stays put (median: the transitions slip)
    fs = np.linalg.norm(np.diff(feet, axis=0)[..., [0, 2]], axis=-1) * FPS
    both = planted[1:] & planted[:-1]
    assert np.median(fs[both]) < 0.02


def test_contact_standing_with_a_noisy_pelvis_does_not_drift():
    """20 s standing on jittery poses and noisy sensors: no flight is read into the pelvis
    noise, and the root stays where the gait step keeps it."""
    n = 1200
    rot = np.eye(3)
    rest_rf = (REST - REST[0])[list(POSITION_JOINTS)]
    q = np.tile([1.0, 0, 0, 0], (2, 1))
    out = {}
    for cls in (GaitTranslator, ContactTranslator):
        tr = cls(REST)
        rng = np.random.default_rng(4)
        flights = []
        for i in range(n):
            tr.step(rest_rf + rng.normal(0, 0.002, rest_rf.shape), rot, rng.normal(0, 0.3, (2, 3)),
                    shank_quat=q, pelvis_acc=rng.normal(0, 1.0, 3))
            flights.append(getattr(tr, "flight", 0.0))
        out[cls] = np.hypot(tr.position[0], tr.position[2])
        assert tr.feet[:, 1].min() == pytest.approx(tr.ankle_height, abs=5e-3)
        assert max(flights) < 0.1
    assert out[ContactTranslator] < 0.03 and out[ContactTranslator] <= out[GaitTranslator] + 1e-3, out
