"""The sans-I/O engine: batching, calibration, the held pose on a bad output, pacing, config."""

from __future__ import annotations


import numpy as np
import pytest
import torch

from fip_bridge.body import rotations as R
from fip_bridge.model import FIP, FIPStream
from fip_bridge.outputs import pose as P
from fip_bridge.outputs.protocol import Calibrate, SetMeasurements, YawReset
from fip_bridge.sensors.calibration import Calibration, CalibrationState
from fip_bridge.sensors.sample import SensorSample
from fip_bridge.server import frame_numpy as F
from fip_bridge.server.config import (ConfigError, DEFAULT_MEASUREMENTS, PerformerConfig,
                                      ServerConfig, apply_overrides, default_sites, from_dict,
                                      load_config, parse_spec)
from fip_bridge.server.demo_clip import DEMO_PATH
from fip_bridge.server.engine import Engine, EngineError
from fip_bridge.server.events import Calibrated, CalibrationProgress
from fip_bridge.server.recording import iter_records, record_samples
from server_fixtures import SITES, motion



def model():
    torch.manual_seed(0)
    return FIP().eval()


def performers(n):
    return [PerformerConfig(i, f"p{i}", dict(DEFAULT_MEASUREMENTS), default_sites(i)) for i in range(n)]


def samples(pid, k, sites=range(6)):
    return [SensorSample("udp", f"{pid}:{SITES[i]}", *motion(k + 7 * pid, i), k / 60) for i in sites]


def test_batched_calibration_equals_calibration_apply():
    e = Engine(performers(3), FIPStream(model()))
    g = torch.Generator().manual_seed(1)
    for p in e.performers[1:]:
        w = R.axis_angle_to_matrix(torch.randn(3, generator=g, dtype=torch.float64))
        s = R.axis_angle_to_matrix(torch.randn(6, 3, generator=g, dtype=torch.float64))
        p.calibration = Calibration(w, s, torch.randn(6, 3, generator=g, dtype=torch.float64))
    for pid in range(3):
        e.ingest(samples(pid, 5), 0.1)
    frames = [p.assembler.frame(0.1) for p in e.performers]
    e._calibration_terms()
    ori, acc = F.calibrated(np.stack([fr.ori for fr in frames]), np.stack([fr.acc for fr in frames]),
                            e._w, e._wt, e._s, e._o)
    ori, acc = torch.from_numpy(ori), torch.from_numpy(acc)
    for p, fr in zip(e.performers, frames):
        o, a = (p.calibration or Calibration()).apply(fr.ori, fr.acc)
        assert torch.allclose(ori[p.index], o, atol=1e-6) and torch.allclose(acc[p.index], a, atol=1e-5)


def fast(m):
    from fip_bridge.model.fast import FastFIPStream
    return FastFIPStream(m, backend="torch")


def onnx(m):
    from fip_bridge.model.fast import FastFIPStream, onnxruntime_available
    if not onnxruntime_available():
        pytest.skip("onnxruntime not installed")
    return FastFIPStream(m, backend="onnxruntime")


@pytest.mark.parametrize("runner", [FIPStream, fast, onnx])
def test_one_batch_equals_each_performer_alone(runner):
    """Performer 1 starts later: only its model row restarts; performer 0 runs on as if alone."""
    m = model()
    both, alone = Engine(performers(2), runner(m)), Engine(performers(1), runner(m))
    out_both, out_alone = [], []
    for k in range(40):
        t = k / 60
        both.ingest(samples(0, k), t)
        alone.ingest(samples(0, k), t)
        if k >= 15:
            both.ingest(samples(1, k), t)
        out_both += both.step(t)
        out_alone += alone.step(t)
    p0 = [p for p in out_both if p.performer == 0]
    assert [p.seq for p in p0] == [p.seq for p in out_alone] == list(range(40))
    for a, b in zip(p0, out_alone):
        assert np.allclose(a.local_quats, b.local_quats, atol=2e-5)
    p1 = [p for p in out_both if p.performer == 1]
    assert len(p1) == 25 and p1[0].seq == 0  # active once all six sites were heard
    # and performer 1, restarted alone mid-run, equals a fresh engine fed only its samples
    solo = Engine([performers(2)[1]], runner(m))
    out_solo = []
    for k in range(15, 40):
        solo.ingest(samples(1, k), k / 60)
        out_solo += solo.step(k / 60)
    for a, b in zip(p1, out_solo):
        assert np.allclose(a.local_quats, b.local_quats, atol=2e-5)


def test_fast_runner_matches_the_reference_stream():
    m = model()
    ref, fst = Engine(performers(1), FIPStream(m)), Engine(performers(1), fast(m))
    for k in range(20):
        for e in (ref, fst):
            e.ingest(samples(0, k), k / 60)
        (a,), (b,) = ref.step(k / 60), fst.step(k / 60)
        assert np.allclose(np.abs((a.local_quats * b.local_quats).sum(-1)), 1.0, atol=1e-4)


def test_poses_are_finite_unit_and_flagged():
    e = Engine(performers(1), FIPStream(model()))
    for k in range(10):
        e.ingest(samples(0, k), k / 60)
        (pose,) = e.step(k / 60)
        for q in (pose.local_quats, pose.global_quats):
            assert q.shape == (24, 4) and q.dtype == np.float32
            assert np.abs(np.linalg.norm(q, axis=-1) - 1).max() < 1e-5
        assert pose.world_positions.shape == (24, 3) and np.isfinite(pose.world_positions).all()
        assert pose.flags == P.NOT_CALIBRATED and pose.root_position is None
    # joint 0 is the (identity-calibrated) pelvis sensor
    q = np.asarray(motion(9, 5)[0])
    assert np.allclose(np.abs(pose.local_quats[0] @ q), 1.0, atol=1e-5)


def test_nonfinite_model_output_holds_the_last_good_pose():
    m = model()
    e = Engine(performers(1), FIPStream(m))
    for k in range(5):
        e.ingest(samples(0, k), k / 60)
        (good,) = e.step(k / 60)
    with torch.no_grad():  # the real network, broken: every output NaN from now on
        m.integral.decoder[0].weight.fill_(float("nan"))
    for k in range(5, 9):
        e.ingest(samples(0, k), k / 60)
        (pose,) = e.step(k / 60)
        assert np.array_equal(pose.local_quats, good.local_quats)
        assert np.isfinite(pose.world_positions).all() and pose.seq == k
    assert e.stats["nonfinite"] == 4


def test_calibration_on_the_demo_clip_undoes_mounting_and_heading():
    e = Engine(performers(1), FIPStream(model()))
    flags, k = [], 0
    for rec in iter_records(DEMO_PATH):
        if rec["k"] != "s":
            continue
        t = rec["t"]
        e.ingest(record_samples(rec), t)
        if k == 3:
            e.command(Calibrate(0, "tpose", countdown_s=0.0, hold_s=2.5), t)
        flags.append(e.step(t)[0].flags)
        k += 1
        if k == 170:  # still in the T-pose hold: every calibrated sensor reads its bone
            fr = e.performers[0].assembler.frame(t)
            ori, acc = e.performers[0].calibration.apply(fr.ori, fr.acc)
            break
    assert flags[0] == P.NOT_CALIBRATED and flags[10] == P.NOT_CALIBRATED | P.CALIBRATING
    assert flags[-1] == 0
    assert np.degrees(R.rotation_angle(ori.double()).max().item()) < 0.5
    assert acc.abs().max() < 1e-3
    states = [ev.state for ev in e.events if isinstance(ev, CalibrationProgress)]
    assert states[-1] == CalibrationState.DONE == "done"
    assert any(isinstance(ev, Calibrated) and ev.performer == 0 for ev in e.events)


def test_commands_validate_and_apply():
    e = Engine(performers(1), FIPStream(model()))
    with pytest.raises(EngineError) as err:
        e.command(Calibrate(7), 0.0)
    assert err.value.code == "unknown_performer"
    with pytest.raises(EngineError):
        e.command(YawReset(0), 0.0)  # no sensors yet
    e.ingest(samples(0, 0), 0.0)
    e.step(0.0)
    e.command(YawReset(0), 0.01)
    assert e.performers[0].calibration is not None
    e.command(SetMeasurements(0, (1, 1.62, 0.5, 0.78)), 0.02)
    p = e.performers[0]
    assert p.needs_reset and p.cfg.measurements["height"] == 1.62 and e.infos()[0].measurements[0] == 1
    with pytest.raises(EngineError):
        e.command(SetMeasurements(0, (0, 3.5, 0.5, 0.8)), 0.03)


def test_site_dropout_sets_and_clears_degraded():
    e = Engine(performers(1), FIPStream(model()))
    flags = []
    for k in range(60):
        sites = range(5) if 20 <= k < 40 else range(6)  # the pelvis goes silent for 1/3 s
        e.ingest(samples(0, k, sites), k / 60)
        flags.append(e.step(k / 60)[0].flags & P.DEGRADED)
    assert not any(flags[:25]) and all(flags[26:40]) and not any(flags[40:])  # stale > 100 ms


def run_pacing(rate_hz: float, seconds: float = 1.0, phase: float = 0.0) -> list[float]:
    """Drive due()/wakeup() as the app does with sensors at ``rate_hz``; -> step times."""
    e = Engine(performers(1), FIPStream(model()))
    steps, k, now = [], 0, 0.0
    next_sample = phase
    while now < seconds:
        wake = e.wakeup(now)
        now = min(next_sample, wake)
        if now == next_sample:
            e.ingest(samples(0, k), now)
            k += 1
            next_sample = phase + k / rate_hz
        if e.due(now):
            e.step(now)
            steps.append(now)
    return steps


@pytest.mark.parametrize("rate", [60.0, 100.0, 200.0])
def test_pacing_keeps_the_model_rate(rate):
    steps = run_pacing(rate)
    fps = (len(steps) - 1) / (steps[-1] - steps[0])
    assert abs(fps - 60.0) < 1.5, fps


def test_pacing_steps_when_a_60hz_frame_completes():
    """Sensors at 60 Hz: after locking on, each step happens at the sample that completes a
    frame, not up to a tick later."""
    steps = run_pacing(60.0, seconds=0.5, phase=0.007)
    sample_times = {round(0.007 + k / 60, 9) for k in range(200)}
    assert all(round(t, 9) in sample_times for t in steps[5:])


def test_config_file_and_overrides(tmp_path):
    f = tmp_path / "fip.toml"
    f.write_text("""
[server]
port = 9000
token = "s3cret"
[[input]]
type = "udp"
port = 9770
[[performer]]
id = 3
name = "Ana"
measurements = { sex = 1, height = 1.64, arm = 0.5, leg = 0.8 }
[performer.sites]
"udp:7:left_forearm" = "left_forearm"
"*:head" = "head"
""")
    cfg = load_config(f)
    assert cfg.port == 9000 and cfg.token == "s3cret" and cfg.host == "127.0.0.1"
    (p,) = cfg.performers
    assert p.id == 3 and p.measurements["sex"] == 1.0
    assert p.site_of("udp", "7:left_forearm") == 0 and p.site_of("osc", "head") == 4
    assert p.site_of("osc", "7:left_forearm") is None
    from fip_bridge.sensors.transports import RECV_BUFFER, sensor_host
    # the udp input's own options fill in its defaults: every interface unless told
    assert cfg.inputs == [{"type": "udp", "port": 9770, "name": "udp", "host": sensor_host(),
                           "performer": 0, "recv_buffer": RECV_BUFFER}]

    class Args:
        host, port, token, fps, calibration_dir, translation = None, 9100, None, None, None, True
        input = ["osc:port=9771,name=o2"]
        output = ["vmc:port=39540"]
        measurements = None
    cfg2 = apply_overrides(cfg, Args)
    assert cfg2.port == 9100 and cfg2.translation and cfg.port == 9000
    assert cfg2.inputs[-1] == {"type": "osc", "port": 9771, "name": "o2", "host": sensor_host(),
                               "performer": 0, "recv_buffer": RECV_BUFFER}
    assert cfg2.outputs[-1]["port"] == 39540 and cfg2.outputs[-1]["rate_hz"] == 60.0
    assert parse_spec("replay:path=a.fiprec,loop=true,speed=2.5") == {
        "type": "replay", "path": "a.fiprec", "loop": True, "speed": 2.5}
    for bad in ({"performer": [{"measurements": {"height": 9.0}}]},
                {"performer": [{"sites": {"udp:1": "elbow"}}]},
                {"performer": [{"id": 1}, {"id": 1}]},
                {"server": {"port": 70000}}, {"server": {"colour": "red"}},
                {"input": [{"port": 1}]}):
        with pytest.raises(ConfigError):
            from_dict(bad)
    assert ServerConfig().performers[0].site_of("serial", "pelvis") == 5


@pytest.mark.parametrize("method", [True, "gait", "contact"])
def test_translation_gives_a_finite_root_position(method):
    e = Engine(performers(1), FIPStream(model()), translation=method)
    assert e.translation and e.translation_method == ("gait" if method is True else method)
    cls = type(e.performers[0].translator).__name__
    assert cls == ("ContactTranslator" if method == "contact" else "GaitTranslator")
    for k in range(20):
        e.ingest(samples(0, k), k / 60)
        (pose,) = e.step(k / 60)
        assert pose.flags & P.TRANSLATION and pose.root_position.shape == (3,)
        assert np.isfinite(pose.root_position).all()
        assert np.allclose(pose.world_positions[0], pose.root_position)


def test_translation_method_is_checked():
    with pytest.raises(ValueError):
        Engine(performers(1), FIPStream(model()), translation="teleport")
    with pytest.raises(ConfigError):
        from_dict({"server": {"translation": True, "translation_method": "teleport"}})
    assert from_dict({"server": {"translation": True, "translation_method": "contact"}}
                     ).translation_method == "contact"
