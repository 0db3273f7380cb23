"""Recording files: round trips bit for bit, refuse damage cleanly, replay a live session
exactly, export to BVH; the bundled demo recording."""

from __future__ import annotations

import asyncio
import json
import signal
import struct
import subprocess
import sys
import time

import msgpack
import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st

from fip_bridge.body import rotations as R
from fip_bridge.body.joints import JOINT_NAMES
from fip_bridge.motion.bvh import load_bvh
from fip_bridge.outputs.protocol import Calibrate
from fip_bridge.sensors.sample import SensorSample
from fip_bridge.server import recording as rec
from fip_bridge.server.demo_clip import DEMO_PATH
from fip_bridge.server.replay import ReplayParser
from server_fixtures import Server, WsClient, config, load_stream, offline_poses, until



def test_samples_commands_and_ticks_round_trip_bit_for_bit(tmp_path):
    path = tmp_path / "a.fiprec"
    batch = [SensorSample("udp", "0:head", (0.1 + 1e-17, -0.2, 5e-324, 0.97), (1 / 3, -0.0, 1e300), 12.5),
             SensorSample("osc", "x/pelvis", (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)]
    with rec.RecordingWriter(path, {"fps": 60.0, "performers": []}) as w:
        w.samples(1.25, batch)
        w.command(1.5, Calibrate(3, "npose", 1.0, 2.0, id=9))
        w.tick(1.75)
    recs = list(rec.iter_records(path))
    assert [r["k"] for r in recs] == ["header", "s", "s", "c", "tick"]
    got = rec.record_samples(recs[1]) + rec.record_samples(recs[2])
    assert got == batch  # dataclass equality: every float identical
    from fip_bridge.outputs.protocol import decode_client
    assert decode_client(recs[3]["cmd"]) == Calibrate(3, "npose", 1.0, 2.0, id=9)
    assert recs[4]["t"] == 1.75


def _file(tmp_path, body: bytes):
    p = tmp_path / "bad.fiprec"
    p.write_bytes(body)
    return p


def test_damaged_files_are_refused_with_a_clear_error(tmp_path):
    header = msgpack.packb({"k": "header", "version": 1})
    good = rec.MAGIC + struct.pack("<I", len(header)) + header
    cases = [b"NOTAREC!" + good[8:], good + b"\x05\x00", good + struct.pack("<I", 50) + b"abc",
             good + struct.pack("<I", rec.MAX_RECORD + 1),
             good + struct.pack("<I", 3) + msgpack.packb([1, 2]),
             rec.MAGIC + struct.pack("<I", 4) + msgpack.packb({"k": "s"}),
             good + struct.pack("<I", 4) + msgpack.packb(msgpack.ExtType(1, b"x"))]
    for body in cases:
        with pytest.raises(rec.RecordingError):
            list(rec.iter_records(_file(tmp_path, body)))


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_fuzzed_records_never_raise_anything_else(tmp_path_factory, data):
    header = msgpack.packb({"k": "header", "version": 1})
    p = tmp_path_factory.mktemp("fz") / "f.fiprec"
    p.write_bytes(rec.MAGIC + struct.pack("<I", len(header)) + header + data)
    try:
        for r in rec.iter_records(p):
            if r["k"] == "s":
                rec.record_samples(r)
    except rec.RecordingError:
        pass
    parser = ReplayParser()
    assert parser.feed(data, 0.0) == [] or parser.stats["samples"] > 0


@pytest.mark.slow
@pytest.mark.parametrize("translation", [None, "contact"])
def test_live_session_replays_offline_bit_for_bit(tmp_path, ckpt, translation):
    """A server fed by the replay input, calibrated over the WebSocket mid-run: re-running
    its recording through a fresh engine gives every recorded output exactly (with the
    contact translation on: its root positions too, the method read from the header)."""
    cfg = config(inputs=[{"type": "replay", "name": "replay", "path": str(DEMO_PATH)}],
                 translation=translation is not None, translation_method=translation or "gait")
    path = tmp_path / "live.fiprec"

    async def main():
        server = Server(cfg, load_stream(str(ckpt)), recording=path)
        await server.start()
        try:
            async with WsClient(server.port) as c:
                await until(lambda: server.stats["steps"] > 5, 30)
                await c.send(Calibrate(0, "tpose", countdown_s=0.0, hold_s=1.0, id=1))
                await until(lambda: server.engine.performers[0].calibration is not None, 30)
                done = server.stats["steps"]
                await until(lambda: server.stats["steps"] > done + 10, 30)
        finally:
            await server.stop()
        return c
    client = asyncio.run(main())
    assert any(m["type"] == "ack" and m["id"] == 1 for m in client.messages)
    recorded = rec.recorded_poses(path)
    replayed = offline_poses(path, cfg, ckpt)
    assert len(recorded) == len(replayed) > 20
    for a, b in zip(recorded, replayed):
        assert (a["performer"], a["seq"], a["t_us"], a["flags"]) == (b.performer, b.seq, b.t_us, b.flags)
        assert a["local_quats"].tobytes() == b.local_quats.astype("<f4").tobytes()
        if translation:
            assert a["root_position"].tobytes() == b.root_position.astype("<f4").tobytes()
    if translation:
        assert rec.read_header(path)["translation"] == translation
        roots = np.array([r["root_position"] for r in recorded])
        assert np.isfinite(roots).all() and np.ptp(roots, axis=0).max() > 0  # it moved
        return
    assert any(r["flags"] == 0 for r in recorded)  # calibrated by the end

    # export of the reconstruction: BVH that the project's own importer reads back
    bvh = tmp_path / "take.bvh"
    n = rec.export_bvh(path, bvh)
    motion = load_bvh(bvh)
    assert n == len(recorded) and motion.num_frames == n
    assert sorted(motion.joint_names) == sorted(JOINT_NAMES)
    order = [motion.joint_names.index(j) for j in JOINT_NAMES]  # BVH lists depth first
    want = R.quat_to_matrix(torch.from_numpy(recorded[-1]["local_quats"].astype(np.float64)))
    got = torch.from_numpy(motion.local_rot[-1][order].astype(np.float64))
    assert R.rotation_angle(want, got).max() < 2e-3


def test_zxy_euler_inverse():
    g = torch.Generator().manual_seed(0)
    m = R.axis_angle_to_matrix(torch.randn(100, 3, generator=g, dtype=torch.float64))
    e = rec.matrix_to_euler_zxy(m.numpy())
    back = R.euler_to_matrix(torch.from_numpy(e), "ZXY")
    assert torch.allclose(back, m, atol=1e-9)


def test_bundled_demo_recording():
    assert DEMO_PATH.stat().st_size < 1 << 20
    h = rec.read_header(DEMO_PATH)
    assert h["fps"] == 60.0 and h["performers"][0]["id"] == 0 and "CMU" in h["source"]
    recs = [r for r in rec.iter_records(DEMO_PATH) if r["k"] == "s"]
    assert len(recs) > 400 and all(len(r["d"]) == 6 for r in recs)
    q = np.array([r["q"] for r in recs])          # (T, 6, 4)
    hold = int(h["hold_s"] * 60)
    assert np.abs(q[:hold] - q[0]).max() < 1e-9   # the T-pose hold is still
    assert np.abs(q[hold + 120:] - q[0]).max() > 0.2  # then it walks
    # raw sensors: a mounting rotation and a heading, not the bones' identity T-pose
    angles = R.rotation_angle(R.quat_to_matrix(torch.from_numpy(q[0])))
    assert (angles > 0.1).all()


def test_replay_synthesises_sensors_from_a_motion_file(tmp_path):
    from motion_fixtures import smpl_joint_map, smpl_motion, write_smpl_bvh
    from fip_bridge.server.replay import HOLD_S, load_schedule
    bvh = tmp_path / "walk.bvh"
    write_smpl_bvh(bvh, smpl_motion(90), 60.0)
    sched = load_schedule(bvh, joint_map=str(smpl_joint_map(tmp_path / "map.json")))
    parser = ReplayParser("replay")
    batches = [parser.feed(data, t) for t, data in sched]
    assert len(batches) >= int(HOLD_S * 60) + 60 and all(len(b) == 6 for b in batches)
    assert [t for t, _ in sched[:3]] == [0.0, 1 / 60, 2 / 60]
    q = np.array([[s.quat for s in b] for b in batches])
    assert np.allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-9)
    assert np.abs(q[:int(HOLD_S * 60)] - q[0]).max() < 1e-9 and np.abs(q[-1] - q[0]).max() > 0.05


def test_a_reloaded_calibration_is_in_the_recording(tmp_path, ckpt):
    from fip_bridge.sensors.calibration import Calibration
    g = torch.Generator().manual_seed(3)
    cal = Calibration(R.axis_angle_to_matrix(torch.randn(3, generator=g, dtype=torch.float64)),
                      R.axis_angle_to_matrix(torch.randn(6, 3, generator=g, dtype=torch.float64)))
    (tmp_path / "cal").mkdir()
    (tmp_path / "cal" / "performer-0.json").write_text(cal.to_json())
    cfg = config(calibration_dir=str(tmp_path / "cal"),
                 inputs=[{"type": "replay", "name": "replay", "path": str(DEMO_PATH), "speed": 8.0}])
    path = tmp_path / "live.fiprec"

    async def main():
        async with Server(cfg, load_stream(str(ckpt)), recording=path) as server:
            await until(lambda: server.stats["steps"] > 20, 30)
    asyncio.run(main())
    recorded = rec.recorded_poses(path)
    replayed = offline_poses(path, cfg, ckpt)
    assert len(recorded) == len(replayed) > 20 and all(r["flags"] == 0 for r in recorded[5:])
    for a, b in zip(recorded, replayed):
        assert a["local_quats"].tobytes() == b.local_quats.astype("<f4").tobytes()


@pytest.mark.slow
@pytest.mark.parametrize("sig", ["SIGTERM", "SIGHUP"])
def test_kill_stops_the_server_as_ctrl_c_does_and_the_recording_is_whole(tmp_path, sig):
    """``kill`` (SIGTERM: systemd, docker stop) or a closed terminal (SIGHUP) stops ``record
    run`` cleanly: exit 0, every record complete, the poses up to the end in the file. By
    default either signal ends the process with the file's buffered tail unwritten."""
    out = tmp_path / "take.fiprec"
    proc = subprocess.Popen(
        [sys.executable, "-m", "fip_bridge.cli", "record", "run", str(out), "--port", "0",
         "--input", f"replay:path={DEMO_PATH},loop=true", "--calibrate", "--runner", "fast"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        end = time.monotonic() + 120   # until started (or its output ends: the exit code tells)
        while "Ctrl-C to stop" not in (proc.stdout.readline() or "Ctrl-C to stop"):
            assert time.monotonic() < end
        time.sleep(3.0)   # poses flow (the clip's 2 s T-pose calibrates it)
        proc.send_signal(getattr(signal, sig))
        said = proc.communicate(timeout=30)[0]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0 and f"{sig}: stopping" in said, said[-2000:]
    records = list(rec.iter_records(out))   # raises on a truncated record
    poses = [r for r in records if r["k"] == "p"]
    assert len(poses) > 60 and records[-1]["k"] in ("p", "tick", "s")
    info = json.loads(subprocess.run([sys.executable, "-m", "fip_bridge.cli", "record", "info",
                                      str(out), "--json"], capture_output=True, text=True,
                                     timeout=60).stdout)
    assert info["records"]["poses"] == len(poses)
