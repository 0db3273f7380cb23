"""The ``replay`` input: a recording file, or sensors synthesised from a motion file, played
at the recorded rate as if the sensors were live.

- A recording (``.fiprec``, ``recording.py``): its sample batches, each at its recorded
  arrival time relative to the first, exactly as recorded (same floats, same input and
  device names unless ``rename``), so a live server sees the same samples again.
- A motion file (BVH, ASF/AMC, or an archive member ``archive.tar.xz::member``): retargeted
  and synthesised with the project's own pipeline (``motion.clip``, as the dataset builder),
  prefixed by a T-pose hold that blends into the motion and
  with raw-sensor effects (a mounting rotation per sensor, a world heading, an accelerometer
  bias), so a calibration has something real to undo.

Config keys: ``path`` (required), ``clip`` (a clip name inside an archive), ``joint_map``
(a joint-map JSON for a rig the built-in maps don't know), ``loop``
(default false), ``speed`` (1.0), ``rename`` (false: keep the recorded input names),
``on_end`` (called after each pass), plus the transports' ``name``, ``clock``, ``parsers``.
"""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path

import msgpack
import numpy as np
import torch

from ..body import rotations as R
from ..body.joints import NUM_SENSORS, ROOT_SENSOR, SENSOR_SITES
from ..sensors.registry import InputSpec
from ..sensors.sample import SensorSample
from ..sensors.wire.conventions import WireParser
from . import recording as rec

HOLD_S = 3.0          # T-pose held before the motion (what the demo calibrates on)
BLEND_S = 1.0         # T-pose -> first motion frame
MOUNT_DEG = 25.0      # RMS mounting rotation of each sensor on its segment
HEADING_DEG = 70.0    # the sensors' world heading, relative to where the performer faces
ACC_BIAS = 0.15       # m/s^2, a constant sensor-frame accelerometer bias (RMS per axis)


class ReplayParser(WireParser):
    """Bytes of one recording ``"s"`` record -> its samples (malformed: counted, dropped)."""

    name = "replay"

    def __init__(self, input_name: str | None = None, conventions=None, rename: bool = False):
        super().__init__(input_name, conventions)
        self.rename = rename

    def feed(self, data: bytes, t_recv: float) -> list[SensorSample]:
        self.stats["packets"] += 1
        try:
            r = rec.decode_record(bytes(data))
            if r["k"] != "s":
                self._count("ignored_records")
                return []
            samples = rec.record_samples(r)
        except (rec.RecordingError, KeyError):
            self._malformed("bad_record")
            return []
        self.stats["samples"] += len(samples)
        if self.rename:
            samples = [SensorSample(self.input, s.device, s.quat, s.acc, s.t) for s in samples]
        return samples


def load_schedule(path: str | Path, clip: str | None = None,
                  joint_map: str | None = None) -> list[tuple[float, bytes]]:
    """``(t relative to the first batch, record bytes)`` for every sample batch to play."""
    if _is_recording(path):
        out, t0 = [], None
        for data in rec.iter_raw(path):
            r = rec.decode_record(data, path)
            if r["k"] == "s":
                t0 = r["t"] if t0 is None else t0
                out.append((r["t"] - t0, data))
        return out
    times, batches, _ = synthesize(path, clip, joint_map=joint_map)
    return [(t, _pack(b, t)) for t, b in zip(times, batches)]


def _is_recording(path) -> bool:
    p = str(path)
    if "::" in p or not Path(p).is_file():
        return False
    with open(p, "rb") as f:
        return f.read(len(rec.MAGIC)) == rec.MAGIC


def _pack(samples: list[SensorSample], t: float) -> bytes:
    return msgpack.packb({"k": "s", "t": t, "n": samples[0].input, "d": [s.device for s in samples],
                          "q": [list(s.quat) for s in samples], "a": [list(s.acc) for s in samples],
                          "ts": [s.t for s in samples]}, use_bin_type=True)


async def run(config: dict, on_samples, stop: asyncio.Event) -> None:
    """Play ``config["path"]`` until ``stop`` (or its end, without ``loop``)."""
    clock = config.get("clock", time.monotonic)
    speed = float(config.get("speed", 1.0))
    if not speed > 0:
        raise ValueError("replay speed must be > 0")
    parser = ReplayParser(config.get("name"), rename=bool(config.get("rename", False)))
    if "parsers" in config:
        config["parsers"].append(parser)
    schedule = await asyncio.to_thread(load_schedule, config["path"], config.get("clip"),
                                       config.get("joint_map"))
    if "on_ready" in config:
        config["on_ready"](("replay", len(schedule)))
    while not stop.is_set():
        start = clock()
        for t, data in schedule:
            wait = start + t / speed - clock()
            if wait > 0:
                try:
                    await asyncio.wait_for(stop.wait(), wait)
                    return
                except asyncio.TimeoutError:
                    pass
            elif stop.is_set():
                return
            samples = parser.feed(data, clock())
            if samples:
                on_samples(samples)
        if "on_end" in config:
            config["on_end"]()
        if not config.get("loop", False):
            await stop.wait()
            return
        await asyncio.sleep(1.0 / 60.0)  # one frame between passes


INPUT = InputSpec("replay", ReplayParser, run, None,
                  "a recording (.fiprec) or a motion file, played at the recorded rate",
                  {"loop": False, "speed": 1.0})


def input_spec(kind: str):
    """The registry's input; ``replay`` straight from this package until its entry point
    (``fip_bridge.inputs``) is installed."""
    from ..sensors.registry import get_input
    try:
        return get_input(kind)
    except KeyError:
        if kind == "replay":
            return INPUT
        raise


# ----------------------------------------------------------------- synthesis from motion

def _random_rotations(n: int, rms_deg: float, g: torch.Generator) -> torch.Tensor:
    aa = torch.randn(n, 3, generator=g, dtype=torch.float64) * math.radians(rms_deg) / math.sqrt(3)
    return R.axis_angle_to_matrix(aa)


def _yaw(deg: float) -> torch.Tensor:
    return R.axis_angle_to_matrix(torch.tensor([0.0, math.radians(deg), 0.0], dtype=torch.float64))


def _load_clip(path, clip: str | None):
    """One clip: a motion file, or ``clip`` (a file stem) inside an archive (only that
    member is parsed: the archive is scanned, not loaded)."""
    import tempfile
    from ..motion.files import iter_motion_files, load_motions
    archive, sep, member = str(path).partition("::")
    want = clip or (Path(member).stem if sep else None)
    if want is None:
        return next(iter(load_motions([archive])))
    for name, opener in iter_motion_files([archive]):
        if Path(name.partition("::")[2] or name).stem == want:
            with tempfile.TemporaryDirectory() as tmp:
                f = Path(tmp) / Path(name.partition("::")[2] or name).name
                f.write_bytes(opener())
                src = next(iter(load_motions([f])))
            src.meta.setdefault("source", name)
            return src
    raise FileNotFoundError(f"no clip {want!r} in {archive}")


def synthesize(path: str | Path, clip: str | None = None, seed: int = 0, input_name: str = "replay",
               max_seconds: float | None = None, fps: float = 60.0, joint_map: str | None = None):
    """A motion file -> ``(times, batches, info)``: raw six-sensor samples per 60 Hz frame,
    ``HOLD_S`` of T-pose blending (``BLEND_S``) into the motion (see the module docstring);
    ``info``: the clip's name, its subject's measurements and rest joints."""
    from ..body.kinematics import forward_kinematics
    from ..body.shapes import BodyTable
    from ..imu.synthesis import synthesize_imu
    from ..motion.clip import own_measurements, smpl_clip
    from ..motion.retarget import JointMap

    src = _load_clip(path, clip)
    smpl, _ = smpl_clip(src, JointMap.load(joint_map) if joint_map else None)
    # the clip on its subject's own skeleton, rounded as the dataset stores it (float32)
    rest32 = smpl.rest_joints.float()
    meas = own_measurements(smpl.rest_joints.double(), BodyTable.load())
    if src.meta.get("sex") is not None:  # AMASS knows the subject's gender
        meas[0] = float(src.meta["sex"])
    local = R.matrix_to_quat(smpl.local_rot).float().double()          # (T, 24, 4)
    root = smpl.root_pos.float().double()                              # (T, 3)
    if max_seconds is not None:
        local, root = local[: int(max_seconds * fps)], root[: int(max_seconds * fps)]
    rest = rest32.double()
    # The hold: a T-pose facing the way the motion starts (its root's heading only).
    m0 = R.quat_to_matrix(local[0, 0])
    head = math.atan2(float(m0[0, 2] - m0[2, 0]), float(m0[0, 0] + m0[2, 2]))
    tpose = torch.zeros(24, 4, dtype=torch.float64)
    tpose[:, 0] = 1.0
    tpose[0] = R.matrix_to_quat(_yaw(math.degrees(head)))
    n_hold, n_blend = int(HOLD_S * fps), int(BLEND_S * fps)
    w = torch.linspace(0, 1, n_blend + 2, dtype=torch.float64)[1:-1]
    w = (0.5 - 0.5 * torch.cos(math.pi * w))[:, None, None]            # ease in and out
    blend = R.quat_slerp(tpose.expand(n_blend, 24, 4), local[:1].expand(n_blend, 24, 4), w)
    quats = torch.cat((tpose.expand(n_hold, 24, 4), blend, local))
    roots = torch.cat((root[:1].expand(n_hold + n_blend, 3), root))
    glob, pos = forward_kinematics(R.quat_to_matrix(quats), rest - rest[0], roots)
    imu = synthesize_imu(glob.float(), pos.float(), fps=fps)
    ori, acc = imu.ori.double(), imu.acc.double()
    # Raw sensors: R_raw = H R M_i, acc_raw = H (a + R M_i b_i). The pelvis mount has no yaw
    # (the calibration takes the body's heading from it, as a real strap on the back).
    g = torch.Generator().manual_seed(seed)
    mount = _random_rotations(NUM_SENSORS, MOUNT_DEG, g)
    aa = R.matrix_to_axis_angle(mount[ROOT_SENSOR])
    mount[ROOT_SENSOR] = R.axis_angle_to_matrix(aa * torch.tensor([1.0, 0.0, 1.0], dtype=aa.dtype))
    bias = torch.randn(NUM_SENSORS, 3, generator=g, dtype=torch.float64) * ACC_BIAS
    h = _yaw(HEADING_DEG)
    raw_ori = h @ ori @ mount
    raw_acc = ((h @ (acc[..., None] + ori @ mount @ bias[..., None]))[..., 0])
    q = R.quat_canonical(R.matrix_to_quat(raw_ori)).numpy()
    a = raw_acc.numpy()
    times, batches = [], []
    for k in range(len(q)):
        t = k / fps
        times.append(t)
        batches.append([SensorSample(input_name, site, tuple(float(v) for v in q[k, i]),
                                     tuple(float(v) for v in a[k, i]), t)
                        for i, site in enumerate(SENSOR_SITES)])
    info = {"clip": src.name, "source": src.meta.get("source", src.path),
            "measurements": [float(v) for v in meas.float()],
            "rest_joints": rest.numpy().tolist(),
            "hold_s": HOLD_S, "blend_s": BLEND_S}
    return times, batches, info
