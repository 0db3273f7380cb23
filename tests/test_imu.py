"""The IMU layer: synthesis against closed forms, corruption magnitudes, normalisation."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings, strategies as st

from fip_bridge.body.joints import (
    JOINT_INDEX, NUM_JOINTS, ROOT_SENSOR, SENSOR_INDEX, SENSOR_SURFACE,
)
from fip_bridge.body.kinematics import forward_kinematics
from fip_bridge.body.rotations import axis_angle_to_matrix, rotation_angle
from fip_bridge.imu.corruption import CorruptionConfig, corrupt
from fip_bridge.imu.normalization import NON_ROOT_SENSORS, normalize
from fip_bridge.imu.synthesis import (
    sensor_orientations, sensor_positions, synthesize_acceleration, synthesize_imu,
)

EPS32 = torch.finfo(torch.float32).eps
SETTINGS = settings(max_examples=25, deadline=None)

# A plausible T-pose (metres, model frame: +X the subject's left, +Y up, +Z forward).
REST = torch.tensor([
    (0.0, 0.0, 0.0), (0.07, -0.09, 0.0), (-0.07, -0.09, 0.0), (0.0, 0.11, 0.0),
    (0.10, -0.47, 0.0), (-0.10, -0.47, 0.0), (0.0, 0.24, 0.0), (0.10, -0.87, 0.0),
    (-0.10, -0.87, 0.0), (0.0, 0.30, 0.0), (0.12, -0.93, 0.12), (-0.12, -0.93, 0.12),
    (0.0, 0.52, 0.0), (0.08, 0.42, 0.0), (-0.08, 0.42, 0.0), (0.0, 0.60, 0.05),
    (0.18, 0.45, 0.0), (-0.18, 0.45, 0.0), (0.44, 0.45, 0.0), (-0.44, 0.45, 0.0),
    (0.70, 0.45, 0.0), (-0.70, 0.45, 0.0), (0.78, 0.45, 0.0), (-0.78, 0.45, 0.0),
], dtype=torch.float64)


def yaw64(angle: torch.Tensor) -> torch.Tensor:
    z = torch.zeros_like(angle)
    return axis_angle_to_matrix(torch.stack((z, angle, z), -1))


def random_pose(seed: int, T: int = 1, scale: float = 0.6) -> torch.Tensor:
    """(T, 24, 3, 3) float64 local rotations."""
    g = torch.Generator().manual_seed(seed)
    return axis_angle_to_matrix(torch.randn(T, NUM_JOINTS, 3, generator=g,
                                            dtype=torch.float64) * scale)


def pose_clip(local: torch.Tensor, root: torch.Tensor):
    """Float64 FK, then float32 as the package sees data."""
    glob, pos = forward_kinematics(local, REST, root_pos=root)
    return glob.float(), pos.float()


def rounding_tol(pos: torch.Tensor, fps: float, n: int, ulps: float = 8.0) -> float:
    """Float32 error of a second difference: 4 terms of ``ulps`` ulps of |p|, / tau^2."""
    return 4.0 * ulps * EPS32 * float(pos.abs().max()) * fps ** 2 / n ** 2


# -- synthesis -----------------------------------------------------------------------

def test_sensor_positions_rest_pose():
    glob, pos = pose_clip(torch.eye(3, dtype=torch.float64).expand(1, 24, 3, 3), None)
    p = sensor_positions(glob, pos)[0]
    elbow, wrist = REST[JOINT_INDEX["L_elbow"]], REST[JOINT_INDEX["L_wrist"]]
    expect = elbow + 0.85 * (wrist - elbow) + torch.tensor(SENSOR_SURFACE[0], dtype=torch.float64)
    torch.testing.assert_close(p[SENSOR_INDEX["left_forearm"]], expect.float())
    head = REST[JOINT_INDEX["head"]] + torch.tensor(SENSOR_SURFACE[4], dtype=torch.float64)
    torch.testing.assert_close(p[SENSOR_INDEX["head"]], head.float())


def test_sensor_surface_offset_rotates_with_segment():
    local = random_pose(3)
    glob, pos = pose_clip(local, torch.zeros(1, 3, dtype=torch.float64))
    p, R = sensor_positions(glob, pos)[0], sensor_orientations(glob)[0]
    s = SENSOR_INDEX["pelvis"]
    torch.testing.assert_close(p[s], pos[0, 0] + R[s] @ torch.tensor(SENSOR_SURFACE[s]))
    torch.testing.assert_close(R[SENSOR_INDEX["right_shank"]], glob[0, JOINT_INDEX["R_knee"]])


def test_quadratic_and_quartic_trajectories_use_the_right_stencil():
    fps, n, T = 60.0, 4, 20
    t = torch.arange(T, dtype=torch.float64) / fps
    h = 1.0 / fps
    quad = (t ** 2)[:, None, None].expand(T, 6, 3)  # exact for any stencil: a = 2
    a = synthesize_acceleration(quad.float(), fps, n).double()
    assert torch.allclose(a, torch.full_like(a, 2.0), atol=rounding_tol(quad, fps, 1))
    # t^4: (p(t+k)+p(t-k)-2p(t))/k^2 = 12 t^2 + 2 k^2, so each frame shows its stencil.
    quart = (t ** 4)[:, None, None].expand(T, 6, 3)
    a = synthesize_acceleration(quart.float(), fps, n).double()[:, 0, 0]
    k = torch.full((T,), float(n) * h, dtype=torch.float64)
    k[:n] = h
    k[T - n:] = h
    expect = 12 * t ** 2 + 2 * k ** 2
    expect[0], expect[-1] = expect[1], expect[-2]
    assert torch.allclose(a, expect, atol=rounding_tol(quart, fps, 1), rtol=0)
    assert torch.equal(synthesize_acceleration(quart[:2].float()), torch.zeros(2, 6, 3))


def circle_error_bound(w: float, r: float, fps: float, n: int) -> float:
    """Truncation error of the second difference on a circle.

    For p(t) = c + R_y(w t) d (radius r), with tau = n / fps,
    (p(t+tau) + p(t-tau) - 2 p(t)) / tau^2 = -w^2 (p - c)_perp * sinc^2(w tau / 2),
    sinc x = sin x / x, so the error is w^2 r (1 - sinc^2(w tau / 2)) <= w^4 r tau^2 / 12
    (the usual tau^2/12 |p''''| term; sinc^2 x >= 1 - x^2 / 3).
    """
    tau = n / fps
    return w ** 4 * r * tau ** 2 / 12.0


def check_circle(acc, pos, axis_point, w, fps, n, T):
    """Compare with -w^2 (p - c) in XZ, frame by frame, with each frame's stencil."""
    radial = (pos.double() - axis_point) * torch.tensor([1.0, 0.0, 1.0], dtype=torch.float64)
    r = float(radial.norm(dim=-1).max())
    expect = -w ** 2 * radial
    err = (acc.double() - expect).norm(dim=-1)  # (T, S)
    inner = slice(n, T - n)
    tol4 = circle_error_bound(w, r, fps, n) + rounding_tol(pos, fps, n) * math.sqrt(3)
    tol1 = circle_error_bound(w, r, fps, 1) + rounding_tol(pos, fps, 1) * math.sqrt(3)
    assert float(err[inner].max()) <= tol4
    assert float(torch.cat((err[1:n], err[T - n:T - 1])).max()) <= tol1
    assert torch.equal(acc[0], acc[1]) and torch.equal(acc[-1], acc[-2])
    # and the bound is not vacuous: the n = 4 stencil's error is a real fraction of it
    return float(err[inner].max()), tol4


def test_rotating_arm_centripetal_acceleration():
    """Left shoulder spinning at w about Y: the forearm IMU circles the shoulder's axis."""
    fps, n, T, w = 60.0, 4, 90, 2.0 * math.pi  # one turn per second
    t = torch.arange(T, dtype=torch.float64) / fps
    local = torch.eye(3, dtype=torch.float64).repeat(T, 24, 1, 1)
    local[:, JOINT_INDEX["L_shoulder"]] = yaw64(w * t)
    glob, pos = pose_clip(local, torch.zeros(T, 3, dtype=torch.float64))
    clip = synthesize_imu(glob, pos, fps=fps, n=n)
    s = SENSOR_INDEX["left_forearm"]
    shoulder = REST[JOINT_INDEX["L_shoulder"]]
    err, tol = check_circle(clip.acc[:, s:s + 1], clip.pos[:, s:s + 1], shoulder, w, fps, n, T)
    r = float(((REST[JOINT_INDEX["L_elbow"]] + 0.85 * (REST[20] - REST[18]))
               - shoulder)[[0, 2]].norm())
    assert abs(float(clip.acc[n:T - n, s].norm(dim=-1).mean()) - w ** 2 * r) <= tol
    assert err > 0.1 * circle_error_bound(w, r, fps, n)  # the derived error is really there
    # the untouched right arm does not move
    assert float(clip.acc[:, SENSOR_INDEX["right_forearm"]].abs().max()) <= rounding_tol(
        clip.pos, fps, 1)


@SETTINGS
@given(w=st.floats(0.5, 8.0), phase=st.floats(-math.pi, math.pi),
       seed=st.integers(0, 10_000))
def test_rigid_body_spinning_about_y(w, phase, seed):
    """Any rigid pose spinning about the world Y axis: every sensor sees w^2 r inwards."""
    fps, n, T = 60.0, 4, 40
    t = torch.arange(T, dtype=torch.float64) / fps
    local = random_pose(seed).repeat(T, 1, 1, 1)
    local[:, 0] = yaw64(w * t + phase) @ local[:, 0]
    glob, pos = pose_clip(local, torch.zeros(T, 3, dtype=torch.float64))
    clip = synthesize_imu(glob, pos, fps=fps, n=n)
    check_circle(clip.acc, clip.pos, torch.zeros(3, dtype=torch.float64), w, fps, n, T)


@SETTINGS
@given(seed=st.integers(0, 10_000),
       v=st.tuples(*[st.floats(-3.0, 3.0)] * 3), p0=st.tuples(*[st.floats(-5.0, 5.0)] * 3))
def test_constant_velocity_root_has_zero_acceleration(seed, v, p0):
    fps, T = 60.0, 30
    t = torch.arange(T, dtype=torch.float64)[:, None] / fps
    root = torch.tensor(p0, dtype=torch.float64) + torch.tensor(v, dtype=torch.float64) * t
    glob, pos = pose_clip(random_pose(seed).repeat(T, 1, 1, 1), root)
    clip = synthesize_imu(glob, pos, fps=fps)
    assert float(clip.acc.abs().max()) <= rounding_tol(clip.pos, fps, 1)


def test_synthesis_batched_equals_per_clip():
    T = 25
    t = torch.arange(T, dtype=torch.float64)[:, None] / 60.0
    clips = [pose_clip(random_pose(s, T, 0.3), torch.sin(t * (s + 1)).expand(T, 3))
             for s in range(3)]
    batched = synthesize_imu(torch.stack([c[0] for c in clips]), torch.stack([c[1] for c in clips]))
    for i, (g, p) in enumerate(clips):
        single = synthesize_imu(g, p)
        for a, b in zip(batched, single):
            assert torch.equal(a[i], b)
    assert batched.ori.shape == (3, T, 6, 3, 3) and batched.acc.shape == (3, T, 6, 3)


# -- normalisation -------------------------------------------------------------------

def random_imu(seed: int, T: int = 10):
    g = torch.Generator().manual_seed(seed)
    ori = axis_angle_to_matrix(torch.randn(T, 6, 3, generator=g, dtype=torch.float64) * 2)
    acc = torch.randn(T, 6, 3, generator=g, dtype=torch.float64) * 10
    return ori.float(), acc.float()


def test_normalize_values_and_layout():
    ori, acc = random_imu(0, T=1)
    x, root = normalize(ori[0], acc[0])
    assert x.shape == (5, 12) and root.shape == (3, 3)
    R0 = ori[0, ROOT_SENSOR]
    torch.testing.assert_close(root, R0)
    for k, i in enumerate(NON_ROOT_SENSORS):
        torch.testing.assert_close(x[k, :3], R0.T @ (acc[0, i] - acc[0, ROOT_SENSOR]) / 30.0)
        rel = R0.T @ ori[0, i]
        torch.testing.assert_close(x[k, 3:6], rel[0])  # row-major: first row first
        torch.testing.assert_close(x[k, 3:].reshape(3, 3), rel)


def test_normalize_frame_by_frame_equals_clip():
    ori, acc = random_imu(1, T=7)
    whole = normalize(ori[None], acc[None])
    assert whole.x.shape == (1, 7, 5, 12) and whole.root_ori.shape == (1, 7, 3, 3)
    for t in range(7):
        x, root = normalize(ori[t], acc[t])
        torch.testing.assert_close(x, whole.x[0, t], rtol=0, atol=1e-6)
        assert torch.equal(root, whole.root_ori[0, t])


@SETTINGS
@given(seed=st.integers(0, 10_000), seed2=st.integers(0, 10_000))
def test_uniform_translation_cancels(seed, seed2):
    """Any root trajectory (here a random smooth one) adds the same acceleration to all
    sensors, which the root-relative acceleration removes."""
    fps, T = 60.0, 40
    t = torch.arange(T, dtype=torch.float64)[:, None] / fps
    g = torch.Generator().manual_seed(seed2)
    c = torch.randn(4, 3, generator=g, dtype=torch.float64)
    wobble = c[0] * t ** 2 + c[1] * torch.sin(5 * t) + c[2] * torch.cos(3 * t) + c[3]
    local = random_pose(seed, T, 0.4)
    clip0 = synthesize_imu(*pose_clip(local, torch.zeros(T, 3, dtype=torch.float64)), fps=fps)
    clip1 = synthesize_imu(*pose_clip(local, wobble), fps=fps)
    assert float((clip1.acc - clip0.acc).abs().max()) > 0.1  # the sensors did accelerate
    x0, x1 = normalize(clip0.ori, clip0.acc).x, normalize(clip1.ori, clip1.acc).x
    tol = 2 * rounding_tol(clip1.pos, fps, 1) / 30.0
    assert float((x1 - x0).abs().max()) <= tol
    # the same at the level of accelerations: add one vector to every sensor
    shift = torch.tensor([3.0, -20.0, 7.0])
    xs = normalize(clip0.ori, clip0.acc + shift).x
    big = float(clip0.acc.abs().max()) + float(shift.abs().max())
    assert float((xs - x0).abs().max()) <= 3 * 4 * EPS32 * big / 30.0  # a few ulps of |a|


@SETTINGS
@given(seed=st.integers(0, 10_000), heading=st.floats(-math.pi, math.pi),
       tilt=st.floats(0.0, 1.0))
def test_normalize_invariant_to_global_heading(seed, heading, tilt):
    """Rotating the whole capture (root included) about Y, or any axis, changes nothing
    but the returned root orientation."""
    ori, acc = random_imu(seed)
    Q = axis_angle_to_matrix(torch.tensor([tilt, heading, 0.0], dtype=torch.float64)).float()
    x0, r0 = normalize(ori, acc)
    x1, r1 = normalize(Q @ ori, (Q @ acc[..., None])[..., 0])
    assert float((x1 - x0).abs().max()) <= 2e-5
    torch.testing.assert_close(r1, Q @ r0)


def test_normalize_rejects_bad_input():
    ori, acc = random_imu(2)
    with pytest.raises(ValueError, match="shape"):
        normalize(ori[:, :5], acc[:, :5])
    with pytest.raises(ValueError, match="acc must have shape"):
        normalize(ori, acc[:-1])
    acc[3, 2, 1] = float("nan")
    with pytest.raises(ValueError, match=r"acc contains 1 non-finite.*\(3, 2, 1\)"):
        normalize(ori, acc)


# -- corruption ----------------------------------------------------------------------

def clean_clip(T=120, B=None, seed=0):
    """Smooth motion: a random pose swaying at ~0.5-1.5 Hz, the root walking forward."""
    g = torch.Generator().manual_seed(seed)
    b = 1 if B is None else B
    base, amp = (torch.randn(2, b, 1, 24, 3, generator=g, dtype=torch.float64) * 0.4).unbind(0)
    freq = 0.5 + torch.rand(b, 1, 24, 1, generator=g, dtype=torch.float64)
    t = torch.arange(T, dtype=torch.float64)[:, None] / 60.0
    local = axis_angle_to_matrix(base + amp * torch.sin(2 * math.pi * freq * t[:, :, None]))
    root = torch.cat((torch.sin(t), 0.9 + 0 * t, t), -1).expand(b, T, 3)
    clip = synthesize_imu(*pose_clip(local, root))
    return clip if B is not None else type(clip)(*(x[0] for x in clip))


def only(**kw) -> CorruptionConfig:
    base = dict(vars(CorruptionConfig.off()))
    base.update(kw)
    return CorruptionConfig(**base)


def assert_rotations(r: torch.Tensor):
    eye = torch.eye(3).expand_as(r)
    assert float((r.transpose(-1, -2) @ r - eye).abs().max()) < 1e-5
    torch.testing.assert_close(torch.linalg.det(r), torch.ones(r.shape[:-2]), atol=1e-5, rtol=0)


MEAN_OVER_RMS = math.sqrt(8.0 / (3.0 * math.pi))  # mean angle / RMS angle, random 3D rotvec


@SETTINGS
@given(seed=st.integers(0, 2 ** 31 - 1))
def test_corrupted_orientations_are_rotations(seed):
    clip = clean_clip(T=60)
    ori, acc = corrupt(clip.ori, clip.acc, CorruptionConfig(), seed)
    assert_rotations(ori)
    assert ori.dtype == torch.float32 and acc.shape == clip.acc.shape
    assert torch.isfinite(acc).all()


@pytest.mark.parametrize("cfg,rms", [
    (only(calibrate=True, calibration_pose_deg=3.0, mounting_deg=10.0), 3.0),
    (only(calibrate=False, mounting_deg=5.0), 5.0),
    (only(ori_noise_deg=0.5), 0.5),
])
def test_orientation_error_magnitudes(cfg, rms):
    B = 400  # 400 clips x 6 sensors x 4 frames: the seeded mean is within ~1% of theory
    ori = clean_clip(T=4, B=B).ori
    out, _ = corrupt(ori, torch.zeros(ori.shape[:-1]), cfg, 7)
    ang = torch.rad2deg(rotation_angle(ori.double(), out.double()))
    assert abs(float(ang.mean()) / (rms * MEAN_OVER_RMS) - 1.0) < 0.05
    assert float(ang.max()) < 4 * rms


def test_heading_drift_is_yaw_and_grows_as_configured():
    # fps = 1 keeps a minute in 61 frames; the magnitudes are per second / minute anyway.
    cfg = only(fps=1.0, heading_init_deg=1.0, heading_rate_deg_per_min=1.0,
               heading_walk_deg_per_sqrt_min=1.5)
    B, T = 1000, 61
    ori = clean_clip(T=T, B=B // 100, seed=1).ori.repeat(100, 1, 1, 1, 1)
    out, _ = corrupt(ori, torch.zeros(ori.shape[:-1]), cfg, 11)
    err = out @ ori.transpose(-1, -2)  # world-side error: a pure yaw
    yaw = torch.atan2(err[..., 0, 2], err[..., 0, 0])
    torch.testing.assert_close(err, yaw64(yaw.double()).float(), atol=1e-5, rtol=0)
    for frame in (0, 30, 60):
        mean_abs = float(torch.rad2deg(yaw[:, frame]).abs().mean())
        expect = cfg.heading_std_deg(frame) * math.sqrt(2.0 / math.pi)
        assert abs(mean_abs / expect - 1.0) < 0.1, (frame, mean_abs, expect)
    assert 1.5 < cfg.heading_std_deg(60.0) < 4.0  # "a few degrees over a minute"


def test_default_orientation_error_is_within_configured_magnitudes():
    cfg = CorruptionConfig()
    clip = clean_clip(T=600, B=4)
    out, _ = corrupt(clip.ori, clip.acc, cfg, 3)
    ang = torch.rad2deg(rotation_angle(clip.ori.double(), out.double()))
    worst_rms = cfg.body_error_deg + cfg.heading_std_deg(10.0) + cfg.ori_noise_deg
    assert 0.5 * cfg.body_error_deg * MEAN_OVER_RMS < float(ang.mean()) < worst_rms
    assert cfg.body_error_deg < cfg.mounting_deg  # calibration removed most of the mounting


def test_accelerometer_noise_bias_and_gravity_leak():
    B, T = 100, 40
    clip = clean_clip(T=T, B=B)
    _, a = corrupt(clip.ori, clip.acc, only(acc_noise=0.15), 5)
    d = a - clip.acc
    assert abs(float(d.std()) / 0.15 - 1.0) < 0.02 and abs(float(d.mean())) < 0.005
    # uncalibrated bias: constant in the sensor frame, ~0.1 m/s^2 per axis
    _, a = corrupt(clip.ori, clip.acc, only(acc_bias=0.1, mounting_deg=10.0), 5)
    local = (clip.ori.transpose(-1, -2) @ (a - clip.acc)[..., None])[..., 0]
    ulps = 8 * EPS32 * float(clip.acc.abs().max())  # a - acc loses a few ulps of |acc|
    assert float((local - local[:, :1]).abs().max()) < ulps  # (mounting is constant too)
    assert abs(float(local[:, 0].pow(2).mean().sqrt()) / 0.1 - 1.0) < 0.1
    # calibrated: at the T-pose orientation only the pose residual of the bias is left
    rest = torch.eye(3).expand(B, T, 6, 3, 3)
    zero = torch.zeros(B, T, 6, 3)
    _, raw = corrupt(rest, zero, only(acc_bias=0.1, mounting_deg=10.0), 5)
    _, cal = corrupt(rest, zero, only(acc_bias=0.1, mounting_deg=10.0, calibrate=True,
                                      calibration_pose_deg=3.0), 5)
    assert float(cal.norm(dim=-1).mean()) < 0.1 * float(raw.norm(dim=-1).mean())
    # tilt noise leaks gravity: acc' - acc = (E - I) g, E the world-side error
    cfg = only(ori_noise_deg=1.0)
    o, a = corrupt(clip.ori, clip.acc, cfg, 9)
    E = o @ clip.ori.transpose(-1, -2)
    leak = (E @ clip.acc[..., None])[..., 0] - clip.acc + (E[..., 1] - torch.tensor([0, 1.0, 0])) * 9.81
    torch.testing.assert_close(a - clip.acc, leak, atol=2e-4, rtol=0)
    assert 0.05 < float((a - clip.acc).norm(dim=-1).mean()) < 0.5


def test_off_is_identity():
    clip = clean_clip(T=50)
    ori, acc = corrupt(clip.ori, clip.acc, CorruptionConfig.off(), 123)
    assert torch.equal(ori, clip.ori) and torch.equal(acc, clip.acc)


def test_seeded_determinism():
    clip = clean_clip(T=50, B=2)
    a = corrupt(clip.ori, clip.acc, None, 42)
    b = corrupt(clip.ori, clip.acc, None, torch.Generator().manual_seed(42))
    c = corrupt(clip.ori, clip.acc, None, 43)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    assert not torch.equal(a[0], c[0]) and not torch.equal(a[1], c[1])
    assert not torch.equal(a[0][0], a[0][1])  # batch elements get their own errors


def test_nan_and_bad_config_raise():
    clip = clean_clip(T=10)
    ori = clip.ori.clone()
    ori[4, 1, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="ori contains 1 non-finite"):
        corrupt(ori, clip.acc, None, 0)
    glob, pos = pose_clip(random_pose(0, 10), torch.zeros(10, 3, dtype=torch.float64))
    pos[2, 7, 1] = float("inf")
    with pytest.raises(ValueError, match="joint_pos contains 1 non-finite"):
        synthesize_imu(glob, pos)
    glob[0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="global_rot contains"):
        synthesize_imu(glob, pos)
    with pytest.raises(ValueError, match="pos contains"):
        synthesize_acceleration(pos)
    with pytest.raises(ValueError, match="acc_noise"):
        CorruptionConfig(acc_noise=-1.0)
    with pytest.raises(ValueError, match="heading_init_deg"):
        CorruptionConfig(heading_init_deg=float("nan"))
