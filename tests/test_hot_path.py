"""The server's per-frame numpy twins equal the torch functions they stand in for, and the
engine's per-stage profile covers every stage."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from fip_bridge.body import kinematics as K
from fip_bridge.body import rotations as R
from fip_bridge.imu.normalization import normalize, normalize_np
from fip_bridge.model import FIP
from fip_bridge.model.fast import FastFIPStream
from fip_bridge.server.config import DEFAULT_MEASUREMENTS, PerformerConfig, default_sites
from fip_bridge.outputs.protocol import SetMeasurements
from fip_bridge.server.engine import Engine
from fip_bridge.server.profile import STAGES, StageTimes
from fip_bridge.sensors.sample import SensorSample
from server_fixtures import SITES, motion


def test_rotation_twins():
    g = torch.Generator().manual_seed(0)
    q = R.quat_normalize(torch.randn(2000, 4, generator=g, dtype=torch.float64))
    m = R.quat_to_matrix(q)
    assert np.abs(R.quat_to_matrix_np(q.numpy()) - m.numpy()).max() < 1e-15
    assert np.abs(R.matrix_to_quat_np(m.numpy()) - R.matrix_to_quat(m).numpy()).max() < 1e-12
    # the hard cases: half turns about each axis, and near them; w >= 0 as the torch one
    aa = torch.tensor([[np.pi, 0, 0], [0, np.pi, 0], [0, 0, np.pi], [0, 0, np.pi - 1e-5],
                       [0, 0, 0]], dtype=torch.float64)
    mm = R.axis_angle_to_matrix(aa)
    got = R.matrix_to_quat_np(mm.numpy().reshape(1, 5, 3, 3))[0]
    assert np.allclose(got, R.matrix_to_quat(mm).numpy(), atol=1e-12) and (got[:, 0] >= 0).all()
    f32 = m.float().numpy()
    assert R.matrix_to_quat_np(f32).dtype == np.float32


def test_fk_and_normalisation_twins():
    g = torch.Generator().manual_seed(1)
    loc = R.axis_angle_to_matrix(torch.randn(5, 24, 3, generator=g))
    rest, root = torch.randn(5, 24, 3, generator=g), torch.randn(5, 3, generator=g)
    glob, pos = K.forward_kinematics(loc, rest, root)
    got = K.joint_positions_np(glob.numpy(), K.rest_offsets(rest).numpy(), root.numpy())
    assert np.abs(got - pos.numpy()).max() < 1e-5
    ori = R.axis_angle_to_matrix(torch.randn(5, 6, 3, generator=g))
    acc = torch.randn(5, 6, 3, generator=g)
    ref = normalize(ori, acc)
    x, root_ori = normalize_np(ori.numpy(), acc.numpy())
    assert np.abs(x - ref.x.numpy()).max() < 1e-6 and np.array_equal(root_ori, ref.root_ori.numpy())


def test_engine_pose_equals_torch_fk_of_its_rotations_and_profiles_every_stage():
    torch.manual_seed(0)
    perf = [PerformerConfig(i, f"p{i}", dict(DEFAULT_MEASUREMENTS), default_sites(i)) for i in range(3)]
    e = Engine(perf, FastFIPStream(FIP().eval(), backend="torch"))
    poses = []
    for k in range(20):
        for pid in range(3):
            e.ingest([SensorSample("udp", f"{pid}:{SITES[i]}", *motion(k + 7 * pid, i), k / 60)
                      for i in range(6)], k / 60)
        poses = e.step(k / 60)
    assert len(poses) == 3
    for p, pose in zip(e.performers, poses):
        # the world pose is FK of the local rotations sent (joint 0: the pelvis in the world)
        local = R.quat_to_matrix(torch.from_numpy(pose.local_quats).double())
        glob, pos = K.forward_kinematics(local, p.rest.double())
        assert np.abs(pos.numpy() - pose.world_positions).max() < 1e-4
        assert np.abs(R.matrix_to_quat(glob).numpy() - pose.global_quats).max() < 1e-4
        assert np.allclose((pose.local_quats.astype(np.float64) ** 2).sum(-1), 1.0, atol=1e-5)
    s = StageTimes.summary(e.profile.ms[:e.profile.frames])
    assert s["frames"] == 20 and set(STAGES) <= set(s)
    assert s["model"]["median_ms"] > 0 and s["fk"]["median_ms"] > 0


@pytest.mark.slow
def test_fused_frame_graph_gives_the_numpy_stages_poses():
    """The ONNX runners' one-graph frame (calibration .. quaternions) against the same model
    step run unfused (float ONNX): calibrated performers, gait translation, a performer that
    starts late (reset_rows), a body change mid-way, and a NaN forced into a row's samples."""
    from fip_bridge.sensors.calibration import Calibration
    from fip_bridge.server.frame_graph import FusedFrameRunner
    torch.manual_seed(0)
    model = FIP().eval()
    g = torch.Generator().manual_seed(3)
    cals = {i: Calibration(R.axis_angle_to_matrix(torch.randn(3, generator=g)),
                           R.axis_angle_to_matrix(torch.randn(6, 3, generator=g)),
                           8.0 * torch.randn(6, 3, generator=g)) for i in (0, 2)}

    def engine(stream):
        perf = [PerformerConfig(i, f"p{i}", dict(DEFAULT_MEASUREMENTS), default_sites(i)) for i in range(3)]
        return Engine(perf, stream, translation=True, calibrations=cals)

    runner = FusedFrameRunner(model, int8=False)
    z = np.zeros((3, 6, 3), np.float32)
    with pytest.raises(RuntimeError, match="before reset"):   # a clear error, not a crash inside
        runner.step_frame(z, z, z, z, z, z)
    with pytest.raises(RuntimeError, match="before reset"):
        runner.warm()
    fused, plain = engine(runner), engine(FastFIPStream(model, backend="onnxruntime"))
    warmed = engine(FusedFrameRunner(model, int8=False))   # the server's keep_warm, every frame
    assert fused._fused and not plain._fused
    worst, frames = 0.0, 0
    for k in range(40):
        for e in (fused, plain, warmed):
            for pid in range(3):
                if pid == 1 and k < 10:
                    continue  # performer 1 starts late: its row alone restarts
                e.ingest([SensorSample("udp", f"{pid}:{SITES[i]}", *motion(k + 7 * pid, i), k / 60)
                          for i in range(6)], k / 60)
            if k == 20:
                e.command(SetMeasurements(2, (1, 1.9, 0.7, 0.95)), k / 60)
            if k == 30:
                e.rows.ori[0, 1] = np.nan   # past the sample checks: the graph must hold it off
        if k > 0:
            warmed.stream.warm()
        a, b, c = fused.step(k / 60), plain.step(k / 60), warmed.step(k / 60)
        for pa, pc in zip(a, c):   # a warm-up run leaves no trace
            assert np.array_equal(pa.local_quats, pc.local_quats) and pa.seq == pc.seq
        assert [p.performer for p in a] == [p.performer for p in b]
        for pa, pb in zip(a, b):
            assert pa.flags == pb.flags and pa.seq == pb.seq
            for f in ("local_quats", "global_quats", "world_positions", "root_position"):
                worst = max(worst, float(np.abs(getattr(pa, f) - getattr(pb, f)).max()))
            assert np.isfinite(pa.world_positions).all()
            assert np.allclose((pa.global_quats.astype(np.float64) ** 2).sum(-1), 1.0, atol=1e-5)
            frames += 1
    assert frames == 3 * 40 - 10 and worst < 1e-5, worst
    s = StageTimes.summary(fused.profile.ms[:fused.profile.frames])
    assert s["model"]["median_ms"] > 0 and s["normalisation"]["median_ms"] == 0


@pytest.mark.parametrize("reads_root", [True, False])
def test_engine_feeds_the_peer_the_root_sensor(reads_root):
    """The TransPose peer reads the root sensor's world rotation, so turning the performer
    (every sensor yawed alike) changes its pose; FIP's root-relative input, and the old peer
    without the root sensor, do not see the turn."""
    from fip_bridge.model import make_stream
    from fip_bridge.model.transpose import TransPose
    torch.manual_seed(0)
    peer = TransPose(root_sensor=reads_root).eval()
    yaw = R.axis_angle_to_quat(torch.tensor([0.0, 1.2, 0.0], dtype=torch.float64))

    def run(turn: bool):
        perf = [PerformerConfig(0, "p0", dict(DEFAULT_MEASUREMENTS), default_sites(0))]
        e = Engine(perf, make_stream(peer))
        for k in range(12):
            samples = []
            for i in range(6):
                q, a = motion(k, i)
                if turn:
                    q = tuple(R.quat_mul(yaw, torch.tensor(q, dtype=torch.float64)).tolist())
                    a = tuple(R.quat_rotate(yaw, torch.tensor(a, dtype=torch.float64)).tolist())
                samples.append(SensorSample("udp", f"0:{SITES[i]}", q, a, k / 60))
            e.ingest(samples, k / 60)
            (pose,) = e.step(k / 60)
        return pose.local_quats[1:]   # below the pelvis: what the turn must not move for FIP

    moved = np.abs(run(True) - run(False)).max()
    assert (moved > 1e-3) if reads_root else (moved < 1e-4), moved


@pytest.mark.slow
def test_two_threads_from_wide_rows_on_give_bit_equal_frames():
    """``--threads auto`` runs a frame of WIDE_ROWS or more performers on two threads. The
    poses must be the bits one thread gives (a replay never depends on the count), and
    the command line refuses a count it cannot use."""
    import argparse
    from fip_bridge.model.onnx_export import WIDE_ROWS
    from fip_bridge.model.runners import step_threads, threads_arg
    from fip_bridge.server.frame_graph import FusedFrameRunner
    assert step_threads("auto") == (1, min(2, os.cpu_count()))
    assert step_threads(3) == (3, 3) and threads_arg("2") == 2 and threads_arg("auto") == "auto"
    for bad in ("0", "-1", "two", "1.5"):
        with pytest.raises(argparse.ArgumentTypeError, match="auto"):
            threads_arg(bad)
    torch.manual_seed(0)
    model = FIP().eval()
    one, auto = FusedFrameRunner(model, threads=1), FusedFrameRunner(model, wide_threads=2)
    assert auto._ort._wide is not auto._ort.session and one._ort._wide is one._ort.session
    n = WIDE_ROWS + 1
    perf = [PerformerConfig(i, f"p{i}", dict(DEFAULT_MEASUREMENTS), default_sites(i)) for i in range(n)]
    engines = [Engine(perf, r) for r in (one, auto)]
    for k in range(12):
        for e in engines:
            e.ingest([SensorSample("udp", f"{pid}:{SITES[i]}", *motion(k + 5 * pid, i), k / 60)
                      for pid in range(n) for i in range(6)], k / 60)
        a, b = (e.step(k / 60) for e in engines)
        assert len(a) == n
        for pa, pb in zip(a, b):
            assert np.array_equal(pa.local_quats, pb.local_quats)
            assert np.array_equal(pa.world_positions, pb.world_positions)
