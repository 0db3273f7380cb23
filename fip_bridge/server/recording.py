"""Recording files (``.fiprec``): raw sensor samples and what the server made of them, so a
session can be played back bit for bit and exported to BVH.

Format (little-endian)::

    magic  b"FIPREC\\r\\n"  (8 bytes)
    record* : uint32 length, then that many bytes of one msgpack map (at most 1 MiB)

The first record is the header ``{"k": "header", "version": 1, "fps", "created",
"performers": [{id, name, measurements, rest_offsets}], ...}``; after it, in the order
the server saw them:

- ``{"k": "s", "t", "n": input, "d": [device], "q": [[w,x,y,z]], "a": [[x,y,z]], "ts": [t]}``:
  one batch of samples as one transport delivered them, ``t`` the arrival time (seconds);
- ``{"k": "c", "t", "cmd": {...}}``: a command handed to the engine (calibrate, ...);
- ``{"k": "tick", "t"}``: the engine stepped at ``t``;
- ``{"k": "p", "t", "perf", "seq", "t_us", "flags", "lq": 24x4 float32 bytes,
  "root": 3 float32 bytes or nil, "p0": pelvis world position, 3 float32 bytes}``: an output.

Floats are msgpack float64, so samples come back bit for bit. Reading never runs code
(plain msgpack: no pickle, no ext types) and stops with ``RecordingError`` on anything
malformed: a bad magic, an oversized or truncated record, a record that is not a map.
"""

from __future__ import annotations

import math
import struct
import time
from pathlib import Path
from typing import Iterator

import msgpack
import numpy as np

from ..body import rotations as R
from ..body.joints import JOINT_NAMES, PARENTS
from ..outputs.protocol import encode_client
from ..sensors.sample import SensorSample

MAGIC = b"FIPREC\r\n"
VERSION = 1
MAX_RECORD = 1 << 20
_LEN = struct.Struct("<I")


class RecordingError(ValueError):
    """A recording file that is not one, or is damaged."""


class RecordingWriter:
    """Append records to a new file; ``close`` (or the context manager) flushes it."""

    def __init__(self, path: str | Path, header: dict):
        self.path = Path(path)
        self.f = open(self.path, "wb")
        self.f.write(MAGIC)
        self._write({"k": "header", "version": VERSION, "created": time.time(), **header})

    def _write(self, rec: dict) -> None:
        data = msgpack.packb(rec, use_bin_type=True)
        if len(data) > MAX_RECORD:
            raise RecordingError(f"record of {len(data)} bytes exceeds {MAX_RECORD}")
        self.f.write(_LEN.pack(len(data)) + data)

    def samples(self, t: float, samples: list[SensorSample]) -> None:
        # A transport delivers one input's batch; split mixed batches to keep one name each.
        by_input: dict[str, list[SensorSample]] = {}
        for s in samples:
            by_input.setdefault(s.input, []).append(s)
        for name, group in by_input.items():
            self._write({"k": "s", "t": float(t), "n": name, "d": [s.device for s in group],
                         "q": [[float(v) for v in s.quat] for s in group],
                         "a": [[float(v) for v in s.acc] for s in group],
                         "ts": [float(s.t) for s in group]})

    def command(self, t: float, cmd) -> None:
        """A protocol command record (``outputs.protocol``), stored as its client bytes."""
        self._write({"k": "c", "t": float(t), "cmd": encode_client(cmd)})

    def tick(self, t: float) -> None:
        self._write({"k": "tick", "t": float(t)})

    def pose(self, t: float, pose) -> None:
        root = None if pose.root_position is None else np.asarray(pose.root_position, "<f4").tobytes()
        self._write({"k": "p", "t": float(t), "perf": int(pose.performer), "seq": int(pose.seq),
                     "t_us": int(pose.t_us), "flags": int(pose.flags),
                     "lq": np.asarray(pose.local_quats, "<f4").tobytes(), "root": root,
                     "p0": np.asarray(pose.world_positions[0], "<f4").tobytes()})

    def flush(self) -> None:
        self.f.flush()

    def close(self) -> None:
        if not self.f.closed:
            self.f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def iter_records(path: str | Path) -> Iterator[dict]:
    """Every record, header first, decoded. Raises ``RecordingError`` on damage."""
    first = True
    for data in iter_raw(path):
        rec = decode_record(data, path)
        if first and (rec["k"] != "header" or rec.get("version") != VERSION):
            raise RecordingError(f"{path}: no version-{VERSION} header")
        first = False
        yield rec


def decode_record(data: bytes, path="recording") -> dict:
    """One record's bytes -> its map (plain msgpack only)."""
    try:
        rec = msgpack.unpackb(data, raw=False, strict_map_key=True, ext_hook=_no_ext)
    except (ValueError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError) as e:
        raise RecordingError(f"{path}: undecodable record: {e}") from None
    if not isinstance(rec, dict) or not isinstance(rec.get("k"), str):
        raise RecordingError(f"{path}: a record is not a map with a kind")
    return rec


def iter_raw(path: str | Path) -> Iterator[bytes]:
    """The bytes of every record, length-checked, undecoded."""
    with open(path, "rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise RecordingError(f"{path}: not a fip-bridge recording (bad magic)")
        while True:
            head = f.read(_LEN.size)
            if not head:
                return
            if len(head) < _LEN.size:
                raise RecordingError(f"{path}: truncated record length at byte {f.tell()}")
            (n,) = _LEN.unpack(head)
            if n > MAX_RECORD:
                raise RecordingError(f"{path}: record of {n} bytes exceeds {MAX_RECORD}")
            data = f.read(n)
            if len(data) < n:
                raise RecordingError(f"{path}: truncated record at byte {f.tell()}")
            yield data


def _no_ext(code, data):
    raise ValueError(f"msgpack ext type {code} is not allowed in recordings")


def read_header(path: str | Path) -> dict:
    return next(iter_records(path))


def record_samples(rec: dict) -> list[SensorSample]:
    """The ``SensorSample``s of one ``"s"`` record, checked (finite, right lengths)."""
    try:
        n, devs, qs, accs, ts = rec["n"], rec["d"], rec["q"], rec["a"], rec["ts"]
        if not (len(devs) == len(qs) == len(accs) == len(ts)):
            raise ValueError("ragged")
        out = []
        for d, q, a, t in zip(devs, qs, accs, ts):
            q, a = tuple(float(v) for v in q), tuple(float(v) for v in a)
            if len(q) != 4 or len(a) != 3 or not all(map(math.isfinite, q + a + (t,))):
                raise ValueError("bad sample")
            out.append(SensorSample(str(n), str(d), q, a, float(t)))
        return out
    except (KeyError, TypeError, ValueError) as e:
        raise RecordingError(f"bad sample record: {e}") from None


def engine_header(engine, cfg) -> dict:
    """What a header needs to rebuild ``engine`` exactly: rate, performers with their site
    maps and measurements, the calibrations they start with; plus what a reader shows."""
    infos = {i.id: i for i in engine.infos()}
    return {
        "fps": cfg.fps, "source": "serve", "stale_after": cfg.stale_after,
        "translation": engine.translation_method or False,   # a method name, or false
        "performers": [{"id": p.cfg.id, "name": p.cfg.name, "measurements": list(infos[p.cfg.id].measurements),
                        "rest_offsets": infos[p.cfg.id].rest_offsets.tolist(),
                        "body": dict(p.cfg.measurements),
                        "sites": [[i, d, s] for (i, d), s in p.cfg.sites.items()]}
                       for p in engine.performers],
        "calibrations": {str(p.cfg.id): p.calibration.to_json()
                         for p in engine.performers if p.calibration is not None},
    }


def recorded_poses(path: str | Path) -> list[dict]:
    """The ``"p"`` records, arrays decoded: ``local_quats (24, 4)``, ``root_position`` or None,
    ``pelvis (3,)``."""
    out = []
    for rec in iter_records(path):
        if rec["k"] == "p":
            lq = np.frombuffer(rec["lq"], "<f4").reshape(24, 4)
            root = None if rec["root"] is None else np.frombuffer(rec["root"], "<f4")
            out.append({"performer": rec["perf"], "seq": rec["seq"], "t_us": rec["t_us"],
                        "flags": rec["flags"], "local_quats": lq, "root_position": root,
                        "pelvis": np.frombuffer(rec["p0"], "<f4")})
    return out


# ---------------------------------------------------------------------------------- BVH

_END_SITE = {10: (0, 0, 0.08), 11: (0, 0, 0.08), 15: (0, 0.18, 0), 22: (0.08, 0, 0),
             23: (-0.08, 0, 0)}


def matrix_to_euler_zxy(m: np.ndarray) -> np.ndarray:
    """Degrees ``(z, x, y)`` with ``m = Rz @ Rx @ Ry`` (BVH's ``ZXY`` order), the inverse of
    ``rotations.euler_to_matrix(.., "ZXY")``."""
    x = np.arcsin(np.clip(m[..., 2, 1], -1.0, 1.0))
    y = np.arctan2(-m[..., 2, 0], m[..., 2, 2])
    z = np.arctan2(-m[..., 0, 1], m[..., 1, 1])
    return np.degrees(np.stack((z, x, y), axis=-1))


def export_bvh(recording: str | Path, out: str | Path, performer: int | None = None) -> int:
    """Write one performer's reconstruction (the ``"p"`` records) as a BVH file in
    centimetres, SMPL-24 hierarchy, ZXY Euler channels. Returns the frame count."""
    import torch
    header = read_header(recording)
    perfs = {p["id"]: p for p in header.get("performers", [])}
    if not perfs:
        raise RecordingError(f"{recording}: the header names no performers")
    pid = min(perfs) if performer is None else performer
    if pid not in perfs:
        raise RecordingError(f"{recording}: no performer {pid} (has {sorted(perfs)})")
    offsets = np.asarray(perfs[pid]["rest_offsets"], dtype=np.float64) * 100.0
    poses = [p for p in recorded_poses(recording) if p["performer"] == pid]
    lines = ["HIERARCHY"]

    def joint(j: int, depth: int) -> None:
        pad = "  " * depth
        kind = "ROOT" if j == 0 else "JOINT"
        lines.append(f"{pad}{kind} {JOINT_NAMES[j]}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}  OFFSET {offsets[j, 0]:.5f} {offsets[j, 1]:.5f} {offsets[j, 2]:.5f}")
        chans = "Xposition Yposition Zposition " if j == 0 else ""
        lines.append(f"{pad}  CHANNELS {6 if j == 0 else 3} {chans}Zrotation Xrotation Yrotation")
        kids = [c for c, p in enumerate(PARENTS) if p == j]
        for c in kids:
            joint(c, depth + 1)
        if not kids:
            e = np.asarray(_END_SITE.get(j, (0, 0.05, 0))) * 100.0
            lines.extend([f"{pad}  End Site", f"{pad}  {{",
                          f"{pad}    OFFSET {e[0]:.5f} {e[1]:.5f} {e[2]:.5f}", f"{pad}  }}"])
        lines.append(f"{pad}}}")

    joint(0, 0)
    fps = float(header.get("fps", 60.0))
    lines += ["MOTION", f"Frames: {len(poses)}", f"Frame Time: {1.0 / fps:.8f}"]
    order = _dfs_order()
    for p in poses:
        mats = R.quat_to_matrix(torch.from_numpy(p["local_quats"].astype(np.float64))).numpy()
        eul = matrix_to_euler_zxy(mats)
        root = p["root_position"] if p["root_position"] is not None else p["pelvis"]
        vals = [*(np.asarray(root, np.float64) * 100.0)]
        for j in order:
            vals += list(eul[j])
        lines.append(" ".join(f"{v:.5f}" for v in vals))
    Path(out).write_text("\n".join(lines) + "\n")
    return len(poses)


def _dfs_order() -> list[int]:
    """Joints in the order the hierarchy lists them (children by index, depth first)."""
    out: list[int] = []

    def visit(j: int) -> None:
        out.append(j)
        for c, p in enumerate(PARENTS):
            if p == j:
                visit(c)

    visit(0)
    return out
