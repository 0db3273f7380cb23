"""The WebSocket protocol's codec (``protocol/SPEC.md``), sans-I/O: records in, bytes out.

Server messages are encoded from plain values and the records in ``pose.py``; client
messages are decoded by :func:`decode_client` into the typed commands below, or a
:class:`ProtocolError` carrying one of the SPEC's error codes. No sockets, clocks or
threads here; the server owns all of those.

Encoding rules (what makes the test vectors byte-stable): msgpack maps with keys in the
SPEC's order, every float as float32, integers in their smallest width, no ``-0.0``.
Nothing non-finite ever leaves: quaternions are re-normalised, non-finite input raises
``ValueError`` (holding the last good pose is the server's job).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence, Union

import msgpack
import numpy as np

from .. import __version__
from ..body.joints import HUMANOID_BONES, JOINT_NAMES, NUM_JOINTS, PARENTS, SENSOR_SITES
from . import conventions, frame_codec
from .pose import ALL_FLAGS, PerformerInfo, PerformerPose

PROTOCOL_VERSION = 1
MAX_CLIENT_MESSAGE = 64 * 1024          # bytes, checked before unpacking
CONVENTIONS = ("unity", "model")
ERROR_CODES = ("bad_message", "unknown_type", "unknown_performer", "invalid_value", "too_large",
               "rate_limited")
CALIBRATION_STATES = ("none", "countdown", "holding", "done", "failed")
SITE_STATES = ("streaming", "stale", "missing")
CALIBRATION_POSES = ("tpose", "npose")
# Plausible adult-to-child bodies (metres); the shipped table spans 1.50-1.99 m in height.
MEASUREMENT_RANGES = {"height": (1.0, 2.5), "arm": (0.2, 1.2), "leg": (0.3, 1.5)}
MAX_PERFORMER_ID = 2**31 - 1
MAX_SUBSCRIBED = 256
CALIBRATION_TIME_RANGE = {"countdown_s": (0.0, 30.0), "hold_s": (0.5, 30.0)}
MAX_ERROR_TEXT = 500

# The unpacker's own limits: a valid client message is a small flat map.
_UNPACK_LIMITS = dict(max_str_len=4096, max_bin_len=1024, max_array_len=1024, max_map_len=64,
                      max_ext_len=0)


_pack = functools.partial(msgpack.packb, use_bin_type=True, use_single_float=True)


class ProtocolError(Exception):
    """A client message the server refuses; ``code`` is one of :data:`ERROR_CODES`."""

    def __init__(self, code: str, message: str, id: int | None = None):
        super().__init__(f"{code}: {message}")
        self.code, self.message, self.id = code, message, id


# -- client commands ---------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class Subscribe:
    performers: tuple[int, ...] | None = None   # None: all, present and future
    convention: str = "unity"
    status: bool = False
    positions: bool = False
    id: int | None = None


@dataclass(frozen=True, slots=True)
class Calibrate:
    performer: int
    pose: str = "tpose"
    countdown_s: float = 3.0
    hold_s: float = 3.0
    id: int | None = None


@dataclass(frozen=True, slots=True)
class YawReset:
    performer: int
    id: int | None = None


@dataclass(frozen=True, slots=True)
class SetMeasurements:
    performer: int
    measurements: tuple[int, float, float, float]   # sex, height, arm, leg
    id: int | None = None


@dataclass(frozen=True, slots=True)
class Ping:
    t_us: int
    id: int | None = None


@dataclass(frozen=True, slots=True)
class Assign:
    """Place the performer's unplaced sensors interactively (``assign`` messages follow)."""
    performer: int
    id: int | None = None


Command = Union[Subscribe, Calibrate, YawReset, SetMeasurements, Ping, Assign]
COMMAND_TYPES = {Subscribe: "subscribe", Calibrate: "calibrate", YawReset: "yaw_reset",
                 SetMeasurements: "set_measurements", Ping: "ping", Assign: "assign"}
ASSIGN_STATES = ("prompt", "assigned", "skipped", "done", "failed")


class SiteStatus(NamedTuple):
    site: str        # one of SENSOR_SITES
    state: str       # one of SITE_STATES
    rate_hz: float   # samples per second over the last second
    acc: float       # |latest acceleration|, m/s^2, world frame, gravity removed


# -- value checks (server side: a bad value is a bug, so ValueError) ---------------------

def _f(x, what: str) -> float:
    try:
        x = float(x)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a number") from None
    if not math.isfinite(x):
        raise ValueError(f"{what} is not finite")
    return x


_i = frame_codec.checked_int


def _choice(x, options, what: str) -> str:
    if x not in options:
        raise ValueError(f"{what} must be one of {options}, not {x!r}")
    return x


def _floats(a: np.ndarray) -> list:
    """float32 values as a flat list; ``+ 0`` turns -0.0 into 0.0."""
    return (np.asarray(a, dtype=np.float32) + np.float32(0)).ravel().tolist()


def convert_positions(p, shape: tuple, convention: str, what: str = "positions") -> np.ndarray:
    """Model-frame positions, checked finite, in ``convention`` (float64)."""
    p = np.asarray(p, dtype=np.float64)
    if p.shape != shape:
        raise ValueError(f"{what} has shape {p.shape}, expected {shape}")
    if not np.isfinite(p).all():
        raise ValueError(f"{what} is not finite")
    return conventions.positions(p, convention)  # the table (conventions.py); no -0.0


def convert_quats(q, convention: str, what: str = "quaternions") -> np.ndarray:
    """(..., 4) wxyz model-frame quaternions, checked finite, re-normalised in float64, in
    ``convention``; every encoder takes its rotations from here."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise ValueError(f"{what} has shape {q.shape}, expected (..., 4)")
    if not np.isfinite(q).all():
        raise ValueError(f"{what} is not finite")
    n = np.sqrt((q * q).sum(-1, keepdims=True))
    if (n < 1e-6).any():
        raise ValueError(f"{what} has a zero quaternion")
    return conventions.quats(q / n, convention)


def _joint_quats(q, convention: str) -> np.ndarray:
    if np.shape(q) != (NUM_JOINTS, 4):
        raise ValueError(f"local_quats has shape {np.shape(q)}, expected {(NUM_JOINTS, 4)}")
    return convert_quats(q, convention, "local_quats")


# -- server -> client --------------------------------------------------------------------

@functools.lru_cache(maxsize=1)
def canonical_rest_offsets() -> np.ndarray:
    """(24, 3) model frame: the mean T-pose of the shipped body table as bone offsets,
    rounded to 0.1 mm so the hello (and its test vector) is stable across machines."""
    from ..body.kinematics import rest_offsets
    from ..body.shapes import default_table
    off = rest_offsets(default_table().rest_joints.double().mean(0)).numpy()
    return np.round(off, 4) + 0.0


def _performer(p: PerformerInfo, convention: str) -> dict:
    sex, height, arm, leg = p.measurements
    return {"id": _i(p.id, "performer id"), "name": str(p.name),
            "measurements": {"sex": _i(sex, "sex"), "height": _f(height, "height"),
                             "arm": _f(arm, "arm"), "leg": _f(leg, "leg")},
            "calibrated": bool(p.calibrated),
            "rest_offsets": _offsets(p.rest_offsets, convention)}


def _offsets(off, convention: str) -> list:
    """(24, 3) rest offsets as 24 [x, y, z] lists."""
    return [_floats(row) for row in convert_positions(off, (NUM_JOINTS, 3), convention,
                                                      "rest_offsets")]


def encode_hello(performers: Sequence[PerformerInfo], fps: float = 60.0,
                 convention: str = "unity", rest_offsets=None, server: str | None = None) -> bytes:
    """The first message; ``convention`` is that of its rest offsets (and the default of
    frames). ``rest_offsets`` (24, 3) model frame, default :func:`canonical_rest_offsets`."""
    _choice(convention, CONVENTIONS, "convention")
    off = canonical_rest_offsets() if rest_offsets is None else rest_offsets
    return _pack({
        "type": "hello", "protocol": PROTOCOL_VERSION,
        "server": server or f"fip-bridge {__version__}", "fps": _f(fps, "fps"),
        "convention": convention, "joints": list(JOINT_NAMES),
        "humanoid_bones": list(HUMANOID_BONES), "parents": list(PARENTS),
        "sites": list(SENSOR_SITES),
        "rest_offsets": _offsets(off, convention),
        "performers": [_performer(p, convention) for p in performers],
    })


def frame_message(pose: PerformerPose, convention: str = "unity", positions: bool = False) -> dict:
    """The ``frame`` map before packing: checked, converted, float32 values."""
    _choice(convention, CONVENTIONS, "convention")
    flags = _i(pose.flags, "flags")
    if flags < 0 or flags & ~ALL_FLAGS:
        raise ValueError(f"unknown flag bits in {flags}")
    root = pose.root_position
    msg = {
        "type": "frame", "performer": _i(pose.performer, "performer"), "seq": _i(pose.seq, "seq"),
        "t_us": _i(pose.t_us, "t_us"),
        "rotations": _floats(_joint_quats(pose.local_quats, convention)),
        "root_position": None if root is None else _floats(
            convert_positions(root, (3,), convention, "root_position")),
        "flags": flags, "latency_us": max(0, _i(pose.latency_us, "latency_us")),
    }
    if positions:
        msg["positions"] = _floats(convert_positions(pose.world_positions, (NUM_JOINTS, 3),
                                                     convention, "world_positions"))
    return msg


def encode_frame(pose: PerformerPose, convention: str = "unity", positions: bool = False) -> bytes:
    """``frame_message`` packed; the server's batch path (``frame_codec``) gives the same
    bytes, and this is it for one pose."""
    _choice(convention, CONVENTIONS, "convention")
    return frame_codec.encode_one(pose, convention, positions)


def encode_status(performer: int, fps: float, latency_ms: float, degraded: bool,
                  sites: Sequence[SiteStatus], calibration_state: str = "none",
                  remaining_s: float = 0.0) -> bytes:
    return _pack({
        "type": "status", "performer": _i(performer, "performer"), "fps": _f(fps, "fps"),
        "latency_ms": _f(latency_ms, "latency_ms"), "degraded": bool(degraded),
        "sites": [{"site": _choice(s.site, SENSOR_SITES, "site"),
                   "state": _choice(s.state, SITE_STATES, "site state"),
                   "rate_hz": _f(s.rate_hz, "rate_hz"), "acc": _f(s.acc, "acc")} for s in sites],
        "calibration": {"state": _choice(calibration_state, CALIBRATION_STATES, "state"),
                        "remaining_s": _f(remaining_s, "remaining_s")},
    })


def encode_calibration(performer: int, state: str, remaining_s: float = 0.0,
                       message: str = "") -> bytes:
    return _pack({"type": "calibration", "performer": _i(performer, "performer"),
                  "state": _choice(state, CALIBRATION_STATES, "state"),
                  "remaining_s": _f(remaining_s, "remaining_s"), "message": str(message)})


def encode_performers(performers: Sequence[PerformerInfo], convention: str = "unity") -> bytes:
    _choice(convention, CONVENTIONS, "convention")
    return _pack({"type": "performers", "convention": convention,
                  "performers": [_performer(p, convention) for p in performers]})


def encode_assign(performer: int, state: str, site: str = "", device: str = "",
                  message: str = "") -> bytes:
    """Interactive site assignment, to the client that asked (``assign`` command)."""
    return _pack({"type": "assign", "performer": _i(performer, "performer"),
                  "state": _choice(state, ASSIGN_STATES, "assign state"),
                  "site": _choice(site, SENSOR_SITES + ("",), "site"), "device": str(device)[:200],
                  "message": str(message)[:MAX_ERROR_TEXT]})


def encode_ack(id: int | None, request: str) -> bytes:
    _choice(request, tuple(COMMAND_TYPES.values()), "request")
    return _pack({"type": "ack", "id": None if id is None else _i(id, "id"), "request": request})


def encode_error(code: str, message: str, id: int | None = None) -> bytes:
    return _pack({"type": "error", "code": _choice(code, ERROR_CODES, "code"),
                  "message": str(message)[:MAX_ERROR_TEXT],
                  "id": None if id is None else _i(id, "id")})


def encode_pong(t_us: int, server_t_us: int) -> bytes:
    return _pack({"type": "pong", "t_us": _i(t_us, "t_us"),
                  "server_t_us": _i(server_t_us, "server_t_us")})


# -- client -> server --------------------------------------------------------------------

def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _get(obj: dict, key: str, cid, default=...):
    if key in obj:
        return obj[key]
    if default is ...:
        raise ProtocolError("bad_message", f"missing {key!r}", cid)
    return default


def _performer_id(x, cid) -> int:
    if not _is_int(x):
        raise ProtocolError("bad_message", "a performer id is an integer", cid)
    if not 0 <= x <= MAX_PERFORMER_ID:
        raise ProtocolError("invalid_value", f"performer id {x} out of range", cid)
    return x


def _number(obj: dict, key: str, cid, lo: float, hi: float, default=...) -> float:
    x = _get(obj, key, cid, default)
    if not isinstance(x, (int, float)) or isinstance(x, bool):
        raise ProtocolError("bad_message", f"{key!r} must be a number", cid)
    x = float(x)
    if not (math.isfinite(x) and lo <= x <= hi):
        raise ProtocolError("invalid_value", f"{key!r} must be in [{lo}, {hi}]", cid)
    return x


def _enum(obj: dict, key: str, cid, options, default) -> str:
    x = _get(obj, key, cid, default)
    if not isinstance(x, str):
        raise ProtocolError("bad_message", f"{key!r} must be a string", cid)
    if x not in options:
        raise ProtocolError("invalid_value", f"{key!r} must be one of {', '.join(options)}", cid)
    return x


def _flag(obj: dict, key: str, cid) -> bool:
    x = _get(obj, key, cid, False)
    if not isinstance(x, bool):
        raise ProtocolError("bad_message", f"{key!r} must be a boolean", cid)
    return x


def _subscribe(obj: dict, cid) -> Subscribe:
    ids = _get(obj, "performers", cid, None)
    if ids is not None:
        if not isinstance(ids, list):
            raise ProtocolError("bad_message", "'performers' must be a list or nil", cid)
        if len(ids) > MAX_SUBSCRIBED:
            raise ProtocolError("invalid_value", f"at most {MAX_SUBSCRIBED} performers", cid)
        ids = tuple(dict.fromkeys(_performer_id(p, cid) for p in ids))  # unique, in order
    return Subscribe(ids, _enum(obj, "convention", cid, CONVENTIONS, "unity"),
                     _flag(obj, "status", cid), _flag(obj, "positions", cid), cid)


def _calibrate(obj: dict, cid) -> Calibrate:
    return Calibrate(_performer_id(_get(obj, "performer", cid), cid),
                     _enum(obj, "pose", cid, CALIBRATION_POSES, "tpose"),
                     _number(obj, "countdown_s", cid, *CALIBRATION_TIME_RANGE["countdown_s"], 3.0),
                     _number(obj, "hold_s", cid, *CALIBRATION_TIME_RANGE["hold_s"], 3.0), cid)


def _yaw_reset(obj: dict, cid) -> YawReset:
    return YawReset(_performer_id(_get(obj, "performer", cid), cid), cid)


def _set_measurements(obj: dict, cid) -> SetMeasurements:
    performer = _performer_id(_get(obj, "performer", cid), cid)
    m = _get(obj, "measurements", cid)
    if not isinstance(m, dict):
        raise ProtocolError("bad_message", "'measurements' must be a map", cid)
    sex = _number(m, "sex", cid, 0.0, 1.0)
    if sex not in (0.0, 1.0):
        raise ProtocolError("invalid_value", "'sex' must be 0 (male) or 1 (female)", cid)
    lengths = tuple(_number(m, k, cid, *MEASUREMENT_RANGES[k]) for k in ("height", "arm", "leg"))
    return SetMeasurements(performer, (int(sex),) + lengths, cid)


def _ping(obj: dict, cid) -> Ping:
    t = _get(obj, "t_us", cid)
    if not _is_int(t):
        raise ProtocolError("bad_message", "'t_us' must be an integer", cid)
    return Ping(t, cid)


def _assign(obj: dict, cid) -> Assign:
    return Assign(_performer_id(_get(obj, "performer", cid), cid), cid)


_PARSERS = {"subscribe": _subscribe, "calibrate": _calibrate, "yaw_reset": _yaw_reset,
            "set_measurements": _set_measurements, "ping": _ping, "assign": _assign}


def decode_client(data) -> Command:
    """One client message (the bytes of one binary WebSocket frame) to a command.

    Raises :class:`ProtocolError` and nothing else: ``too_large`` over 64 KiB (checked
    before unpacking), ``bad_message`` for non-msgpack, non-map, missing or mistyped
    fields, ``unknown_type``, ``invalid_value`` for values out of range. Unknown keys are
    ignored. The error carries the message's ``id`` once it could be read.
    """
    if isinstance(data, str):
        raise ProtocolError("bad_message", "text frames are refused: send binary msgpack")
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ProtocolError("bad_message", "a message is bytes")
    if memoryview(data).nbytes > MAX_CLIENT_MESSAGE:
        raise ProtocolError("too_large", f"a client message is at most {MAX_CLIENT_MESSAGE} bytes")
    try:
        obj = msgpack.unpackb(data, raw=False, strict_map_key=True, **_UNPACK_LIMITS)
    except Exception as e:  # msgpack raises several types for malformed input
        raise ProtocolError("bad_message", f"not one msgpack value ({type(e).__name__})") from None
    if not isinstance(obj, dict):
        raise ProtocolError("bad_message", "a message is a msgpack map")
    cid = obj.get("id")
    if cid is not None and not _is_int(cid):
        raise ProtocolError("bad_message", "'id' must be an integer")
    kind = obj.get("type")
    if not isinstance(kind, str):
        raise ProtocolError("bad_message", "no string 'type'", cid)
    parser = _PARSERS.get(kind)
    if parser is None:
        raise ProtocolError("unknown_type", f"unknown type {kind[:64]!r}", cid)
    return parser(obj, cid)


def encode_client(command: Command) -> bytes:
    """A command as a client sends it (tests, examples and Python clients use this); floats
    go as float64, as JavaScript clients send them."""
    kind = COMMAND_TYPES[type(command)]
    msg = {"type": kind}
    if command.id is not None:
        msg["id"] = command.id
    if isinstance(command, Subscribe):
        msg.update(performers=None if command.performers is None else list(command.performers),
                   convention=command.convention, status=command.status)
        if command.positions:
            msg["positions"] = True
    elif isinstance(command, Calibrate):
        msg.update(performer=command.performer, pose=command.pose,
                   countdown_s=command.countdown_s, hold_s=command.hold_s)
    elif isinstance(command, (YawReset, Assign)):
        msg.update(performer=command.performer)
    elif isinstance(command, SetMeasurements):
        sex, height, arm, leg = command.measurements
        msg.update(performer=command.performer,
                   measurements={"sex": sex, "height": height, "arm": arm, "leg": leg})
    else:
        msg.update(t_us=command.t_us)
    return msgpack.packb(msg, use_bin_type=True)
