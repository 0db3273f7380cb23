"""The ``frame`` message for a batch of poses at once, into preallocated buffers.

Byte for byte what packing ``protocol.frame_message`` gives (the tests hold it to that), but
the per-frame work is a few numpy operations for the whole batch: the rotations, root and
positions of every pose are converted together and written straight into msgpack float32
records (``0xca`` + big-endian value) kept from frame to frame; only the small integers are
packed one by one. A message is ``head + msgpack(latency_us) + tail``, so the server stamps
the latency when the message is complete, not before the batch was converted.
"""

from __future__ import annotations

from typing import Sequence

import msgpack
import numpy as np

from ..body.joints import NUM_JOINTS
from . import conventions
from .pose import ALL_FLAGS, PerformerPose

_F32 = np.dtype([("tag", "u1"), ("v", ">f4")])   # one msgpack float32
_pack = msgpack.packb
_KEYS = {k: _pack(k) for k in ("type", "performer", "seq", "t_us", "rotations", "root_position",
                               "flags", "latency_us", "positions")}
_TYPE = _KEYS["type"] + _pack("frame") + _KEYS["performer"]
_ROT = _KEYS["rotations"] + b"\xdc" + (4 * NUM_JOINTS).to_bytes(2, "big")
_POS = _KEYS["positions"] + b"\xdc" + (3 * NUM_JOINTS).to_bytes(2, "big")
_ROOT = _KEYS["root_position"]
_NIL, _ARRAY3 = b"\xc0", b"\x93"


def checked_int(x, what: str) -> int:
    """``x`` as an int, or ``ValueError`` (bools and non-integral numbers are refused); the
    common case, an int already, is one isinstance check (the frame encoder's hot path)."""
    if isinstance(x, bool) or not isinstance(x, (int, np.integer)):
        try:
            if isinstance(x, bool) or int(x) != x:
                raise ValueError
        except (TypeError, ValueError, OverflowError):
            raise ValueError(f"{what} must be an integer") from None
    return int(x)


def _unit(q: np.ndarray, what: str) -> np.ndarray:
    if not np.isfinite(q).all():
        raise ValueError(f"{what} is not finite")
    n = np.sqrt((q * q).sum(-1, keepdims=True))
    if (n < 1e-6).any():
        raise ValueError(f"{what} has a zero quaternion")
    return q / n


class FrameEncoder:
    """Keeps one buffer per (part, convention), grown to the largest batch seen."""

    def __init__(self):
        self._bufs: dict[tuple[str, str], np.ndarray] = {}

    def _records(self, part: str, convention: str, values: np.ndarray) -> np.ndarray:
        """``values (k, n)`` float64 -> (k, n) msgpack float32 records (a reused buffer)."""
        k, n = values.shape
        buf = self._bufs.get((part, convention))
        if buf is None or buf.shape[0] < k:
            buf = np.zeros((max(k, 2 * (0 if buf is None else buf.shape[0])), n), _F32)
            buf["tag"] = 0xCA
            self._bufs[part, convention] = buf
        buf["v"][:k] = values.astype(np.float32) + np.float32(0)   # + 0: no -0.0
        return buf[:k]

    def encode(self, poses: Sequence[PerformerPose], convention: str = "unity",
               positions: bool = False) -> list[tuple[bytes, bytes]]:
        """``(head, tail)`` per pose; the message is ``finish(head, latency_us, tail)``.
        Raises ``ValueError`` for a pose the protocol cannot carry (non-finite, bad shape,
        unknown flags), as ``protocol.frame_message`` does."""
        k = len(poses)
        if k == 0:
            return []
        q = np.asarray(np.stack([p.local_quats for p in poses]), np.float64)
        if q.shape != (k, NUM_JOINTS, 4):
            raise ValueError(f"local_quats has shape {q.shape[1:]}, expected {(NUM_JOINTS, 4)}")
        rot = self._records("rot", convention, conventions.quats(_unit(q, "local_quats"),
                                                                  convention).reshape(k, -1))
        with_root = [i for i, p in enumerate(poses) if p.root_position is not None]
        roots = {}
        if with_root:
            r = np.asarray(np.stack([poses[i].root_position for i in with_root]), np.float64)
            if r.shape != (len(with_root), 3) or not np.isfinite(r).all():
                raise ValueError("root_position must be 3 finite numbers")
            recs = self._records("root", convention, conventions.positions(r, convention))
            roots = {i: _ARRAY3 + recs[j].tobytes() for j, i in enumerate(with_root)}
        pos = None
        if positions:
            w = np.asarray(np.stack([p.world_positions for p in poses]), np.float64)
            if w.shape != (k, NUM_JOINTS, 3) or not np.isfinite(w).all():
                raise ValueError(f"world_positions must be {(NUM_JOINTS, 3)} finite numbers")
            pos = self._records("pos", convention, conventions.positions(w, convention).reshape(k, -1))
        head_byte = b"\x89" if positions else b"\x88"   # a fixmap of 9 or 8 keys
        out = []
        for i, p in enumerate(poses):
            flags = checked_int(p.flags, "flags")
            if flags < 0 or flags & ~ALL_FLAGS:
                raise ValueError(f"unknown flag bits in {flags}")
            head = b"".join((
                head_byte, _TYPE, _pack(checked_int(p.performer, "performer")),
                _KEYS["seq"], _pack(checked_int(p.seq, "seq")),
                _KEYS["t_us"], _pack(checked_int(p.t_us, "t_us")),
                _ROT, rot[i].tobytes(), _ROOT, roots.get(i, _NIL),
                _KEYS["flags"], _pack(flags), _KEYS["latency_us"]))
            out.append((head, b"" if pos is None else _POS + pos[i].tobytes()))
        return out


def finish(head: bytes, latency_us: int, tail: bytes) -> bytes:
    return head + _pack(max(0, int(latency_us))) + tail


_ENCODER = FrameEncoder()


def encode_one(pose: PerformerPose, convention: str, positions: bool) -> bytes:
    head, tail = _ENCODER.encode([pose], convention, positions)[0]
    return finish(head, checked_int(pose.latency_us, "latency_us"), tail)
