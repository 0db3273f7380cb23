"""Calibration with no future frames: heading alignment, sensor-to-bone and accelerometer offsets.

As the peers do (``shared/docs/fip-reference.md``, Calibration), with ``W`` = world2body,
``S_i`` = sensor2bone and ``o_i`` the acceleration offset of site ``i``:

    R_cal_i = W R_i S_i        a_cal_i = W a_i - o_i

Samples arrive in the model frame with +Y up but an arbitrary heading, and each sensor is
strapped on at an unknown angle. The performer holds the calibration pose (the model's
initial pose: T-pose or N-pose, :func:`calibration_pose`) for a few seconds, facing what
becomes +Z; then

- ``W`` is the yaw that turns the pelvis (or head) sensor's heading to +Z. A sensor's heading
  is only the body's if its mounting yaw is known: ``heading_mount`` is the sensor's nominal
  rotation relative to its bone (identity: the sensor's axes along the body's, x left,
  y up, z forward); any tilt in it is harmless (``S`` absorbs it), a yaw in it is not;
- ``S_i = (W R_i)^T G_i``, with ``R_i`` the mean hold orientation and ``G_i`` the global
  rotation of site ``i``'s bone in the pose, so each calibrated sensor reads its bone;
- ``o_i`` = the mean of ``W a_i`` over the hold (the body is still, so that is bias).

The hold fails if any sensor turns more than ``max_rotation_deg`` (default 10 degrees)
from its orientation when the hold began. A yaw reset (:meth:`Calibration.yaw_reset`)
re-aims only ``W`` from the current pelvis heading, keeping the mounting offsets.
"""

from __future__ import annotations

import json
import math
from enum import StrEnum
import re
from pathlib import Path

import numpy as np
import torch

from ..body import rotations as R
from ..body.joints import NUM_SENSORS, REGRESSED_JOINTS, ROOT_SENSOR, SENSOR_INDEX, SENSOR_SEGMENT

Tensor = torch.Tensor
FORMAT = "fip_bridge.calibration/1"
MAX_FILE_BYTES = 64 * 1024     # a saved calibration is ~2 KB
MAX_JSON_DEPTH = 8             # it nests 4 deep (sensor2bone)
MAX_ACC_OFFSET = 49.0          # m/s^2 (5 g): a bias beyond this is a broken sensor or file
_JSON_NESTING = re.compile(r'[\[\]{}"\\]')
POSES = ("tpose", "npose")
_DT = torch.float64  # calibration maths in double; apply() returns the input's precision


def _yaw_matrix(angle: float) -> Tensor:
    """Rotation by ``angle`` radians about +Y (up)."""
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], dtype=_DT)


def heading(m: Tensor) -> float:
    """Yaw (radians about +Y) of the pure-yaw rotation nearest to ``m`` (3, 3).

    Maximising trace(Ry(t)^T m) gives t = atan2(m02 - m20, m00 + m22): exact for a pure yaw,
    and well defined for a tilted body (unlike projecting one axis, which fails when that
    axis points up)."""
    return math.atan2(float(m[0, 2] - m[2, 0]), float(m[0, 0] + m[2, 2]))


def calibration_pose(pose: str = "tpose") -> Tensor:
    """The model's initial pose: root-relative global rotations (15, 3, 3) of ``REGRESSED_JOINTS``.

    T-pose: identity everywhere (SMPL's rest pose, arms out along +-X, palms down).
    N-pose: standing, arms straight down at the sides, palms facing the thighs: the
    shoulders (16, 17) and elbows (18, 19) rotated 90 degrees about the forward axis (+Z),
    the left by -90 (+X to -Y), the right by +90 (-X to -Y); collars and the rest identity.
    """
    if pose not in POSES:
        raise ValueError(f"pose must be one of {POSES}, got {pose!r}")
    out = torch.eye(3, dtype=_DT).repeat(len(REGRESSED_JOINTS), 1, 1)
    if pose == "npose":
        quarter = math.pi / 2
        for joint, sign in ((16, -1.0), (18, -1.0), (17, 1.0), (19, 1.0)):
            aa = torch.tensor([0.0, 0.0, sign * quarter], dtype=_DT)
            out[REGRESSED_JOINTS.index(joint)] = R.axis_angle_to_matrix(aa)
    return out


def site_rotations(pose: str = "tpose") -> Tensor:
    """(6, 3, 3) global rotation of each sensor site's bone in the pose, root facing +Z."""
    rel = calibration_pose(pose)
    out = torch.eye(3, dtype=_DT).repeat(NUM_SENSORS, 1, 1)
    for i, seg in enumerate(SENSOR_SEGMENT):
        if seg in REGRESSED_JOINTS:
            out[i] = rel[REGRESSED_JOINTS.index(seg)]
    return out


def _as_rotations(ori) -> Tensor:
    """(..., 6, 4) wxyz quaternions or (..., 6, 3, 3) matrices -> matrices (a tensor)."""
    t = torch.as_tensor(np.asarray(ori) if not isinstance(ori, Tensor) else ori)
    if t.shape[-1] == 4:
        return R.quat_to_matrix(t)
    if t.shape[-2:] == (3, 3):
        return t
    raise ValueError(f"ori must be (..., 6, 4) quaternions or (..., 6, 3, 3), got {tuple(t.shape)}")


class Calibration:
    """The three calibration terms; identity (no correction) by default. Immutable in use:
    ``yaw_reset`` returns a new one, so a frame never sees half an update."""

    def __init__(self, world2body=None, sensor2bone=None, acc_offset=None, pose: str = "tpose"):
        self.world2body = (torch.eye(3, dtype=_DT) if world2body is None
                           else torch.as_tensor(world2body, dtype=_DT).clone())
        self.sensor2bone = (torch.eye(3, dtype=_DT).repeat(NUM_SENSORS, 1, 1) if sensor2bone is None
                            else torch.as_tensor(sensor2bone, dtype=_DT).clone())
        self.acc_offset = (torch.zeros(NUM_SENSORS, 3, dtype=_DT) if acc_offset is None
                           else torch.as_tensor(acc_offset, dtype=_DT).clone())
        self.pose = pose
        self._check()
        self._cache: dict = {}

    def _check(self) -> None:
        shapes = {"world2body": (3, 3), "sensor2bone": (NUM_SENSORS, 3, 3),
                  "acc_offset": (NUM_SENSORS, 3)}
        for name, shape in shapes.items():
            t = getattr(self, name)
            if tuple(t.shape) != shape or not bool(torch.isfinite(t).all()):
                raise ValueError(f"calibration {name} must be finite {shape}, got {tuple(t.shape)}")
        for name in ("world2body", "sensor2bone"):
            m = getattr(self, name)
            eye = torch.eye(3, dtype=_DT)
            if (m @ m.transpose(-1, -2) - eye).abs().max() > 1e-4 or (torch.det(m) < 0).any():
                raise ValueError(f"calibration {name} is not a rotation")
            setattr(self, name, R.orthonormalize(m))  # remove float noise from a saved file
        if float(self.acc_offset.abs().max()) > MAX_ACC_OFFSET:
            raise ValueError(f"calibration acc_offset beyond {MAX_ACC_OFFSET:g} m/s^2")
        if not isinstance(self.pose, str) or self.pose not in POSES:
            raise ValueError(f"calibration pose must be one of {POSES}, got {self.pose!r}")

    def _terms(self, dtype, device):
        key = (dtype, device)
        if key not in self._cache:
            self._cache[key] = tuple(t.to(dtype=dtype, device=device) for t in
                                     (self.world2body, self.sensor2bone, self.acc_offset))
        return self._cache[key]

    def apply(self, ori, acc) -> tuple[Tensor, Tensor]:
        """``ori`` (..., 6, 4) wxyz or (..., 6, 3, 3), ``acc`` (..., 6, 3), numpy or torch ->
        calibrated ``(ori (..., 6, 3, 3), acc (..., 6, 3))`` tensors in the body-aligned
        model frame, in the input's float precision."""
        rot = _as_rotations(ori)
        a = torch.as_tensor(np.asarray(acc) if not isinstance(acc, Tensor) else acc)
        if not rot.is_floating_point():
            rot = rot.to(torch.float32)
        w, s, o = self._terms(rot.dtype, rot.device)
        a = a.to(rot.dtype)
        return w @ rot @ s, (a @ w.T) - o

    def yaw_reset(self, ori_now, site: int = ROOT_SENSOR) -> "Calibration":
        """Heading-only reset: the performer faces forward now; turn ``world2body`` so the
        calibrated pelvis (``site``) heading is zero. Mounting offsets and acc offsets are
        kept; the acc offsets are body-frame, so they turn with nothing."""
        rot = _as_rotations(ori_now).to(_DT)
        cal_site = self.world2body @ rot[site] @ self.sensor2bone[site]
        turn = _yaw_matrix(-heading(cal_site))
        return Calibration(turn @ self.world2body, self.sensor2bone, self.acc_offset, self.pose)

    def to_json(self) -> str:
        return json.dumps({
            "format": FORMAT, "pose": self.pose,
            "world2body": self.world2body.tolist(), "sensor2bone": self.sensor2bone.tolist(),
            "acc_offset": self.acc_offset.tolist(),
        })

    @classmethod
    def from_json(cls, text: str) -> "Calibration":
        """Parse a saved calibration; ValueError on anything but a valid one: at most
        ``MAX_FILE_BYTES`` and ``MAX_JSON_DEPTH`` deep (checked before parsing, so a hostile
        file cannot exhaust the stack), every value a finite number of the right shape."""
        if len(text) > MAX_FILE_BYTES:
            raise ValueError(f"bad calibration file: larger than {MAX_FILE_BYTES} bytes")
        if _json_depth(text) > MAX_JSON_DEPTH:
            raise ValueError(f"bad calibration file: nested deeper than {MAX_JSON_DEPTH}")
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise ValueError(f"bad calibration file: {e}") from None
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            got = d.get("format") if isinstance(d, dict) else type(d).__name__
            raise ValueError(f"not a {FORMAT} file (format {got!r})")
        shapes = {"world2body": (3, 3), "sensor2bone": (NUM_SENSORS, 3, 3),
                  "acc_offset": (NUM_SENSORS, 3)}
        for name, shape in shapes.items():
            if name not in d or not _numbers(d[name], shape):
                raise ValueError(f"bad calibration file: {name} must be {shape} finite numbers")
        return cls(d["world2body"], d["sensor2bone"], d["acc_offset"], d.get("pose", "tpose"))

    @classmethod
    def load(cls, path: str | Path) -> "Calibration":
        """A calibration file (OSError, or ValueError for one that is not valid), reading no
        more than ``MAX_FILE_BYTES`` + 1 bytes of it."""
        with open(path, "rb") as f:
            data = f.read(MAX_FILE_BYTES + 1)
        if len(data) > MAX_FILE_BYTES:
            raise ValueError(f"bad calibration file: larger than {MAX_FILE_BYTES} bytes")
        return cls.from_json(data.decode("utf-8"))


def _json_depth(text: str) -> int:
    """The deepest bracket nesting in a JSON text, strings skipped, without parsing it."""
    depth = deepest = 0
    in_str = escaped = False
    for m in _JSON_NESTING.finditer(text):
        c = m.group()
        if in_str:
            if escaped:
                escaped = False
            elif c == "\\":
                escaped = text[m.end():m.end() + 1] in ('"', "\\")  # the next match is escaped
            elif c == '"':
                in_str = False
        elif c == '"':
            in_str = True
        elif c in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif c in "]}":
            depth -= 1
    return deepest


def _numbers(v, shape: tuple[int, ...]) -> bool:
    """``v`` is nested lists of exactly ``shape``, every leaf a finite int or float."""
    if not shape:
        return (isinstance(v, (int, float)) and not isinstance(v, bool)
                and math.isfinite(v))
    return (isinstance(v, list) and len(v) == shape[0]
            and all(_numbers(x, shape[1:]) for x in v))


def apply_many(calibrations: list[Calibration], ori, acc) -> tuple[Tensor, Tensor]:
    """Every performer's calibration in one batched step: ``ori`` (B, 6, 4 | 3, 3) and
    ``acc`` (B, 6, 3), row ``b`` calibrated by ``calibrations[b]`` (the server's frame)."""
    rot = _as_rotations(ori)
    if not rot.is_floating_point():
        rot = rot.to(torch.float32)
    if rot.dim() != 4 or rot.shape[0] != len(calibrations):
        raise ValueError(f"expected {len(calibrations)} performers' (6, ...) frames, "
                         f"got {tuple(rot.shape)}")
    terms = [c._terms(rot.dtype, rot.device) for c in calibrations]
    w, s, o = (torch.stack(t) for t in zip(*terms))
    a = torch.as_tensor(np.asarray(acc) if not isinstance(acc, Tensor) else acc).to(rot.dtype)
    return w[:, None] @ rot @ s, a @ w.transpose(-1, -2) - o


class CalibrationState(StrEnum):
    """A calibrator's state (the values are the protocol's ``calibration`` states)."""

    NONE = "none"
    COUNTDOWN = "countdown"
    HOLDING = "holding"
    DONE = "done"
    FAILED = "failed"

    @property
    def active(self) -> bool:
        """Counting down or holding: frames are flagged ``CALIBRATING``."""
        return self in (CalibrationState.COUNTDOWN, CalibrationState.HOLDING)


class Calibrator:
    """The hold, as a state machine driven by frames and the caller's clock:
    ``none -> countdown -> holding -> done | failed``. ``start`` (re)starts it; ``push`` every
    frame; when ``state == "done"``, ``result`` is the new :class:`Calibration`."""

    def __init__(self, heading_site: str = "pelvis", heading_mount=None,
                 max_rotation_deg: float = 10.0, min_frames: int = 10):
        if heading_site not in ("pelvis", "head"):
            raise ValueError(f"heading_site must be 'pelvis' or 'head', got {heading_site!r}")
        self.heading_index = SENSOR_INDEX[heading_site]
        self.heading_mount = (torch.eye(3, dtype=_DT) if heading_mount is None
                              else torch.as_tensor(heading_mount, dtype=_DT))
        self.max_rotation_deg = float(max_rotation_deg)
        self.min_frames = int(min_frames)
        self.state = CalibrationState.NONE
        self.reason = ""
        self.result: Calibration | None = None
        self._now = 0.0

    def start(self, pose: str = "tpose", countdown_s: float = 3.0, hold_s: float = 3.0,
              now: float = 0.0) -> None:
        if pose not in POSES:
            raise ValueError(f"pose must be one of {POSES}, got {pose!r}")
        if not (countdown_s >= 0 and hold_s > 0):
            raise ValueError("countdown_s must be >= 0 and hold_s > 0")
        self.pose, self.state, self.reason, self.result = pose, CalibrationState.COUNTDOWN, "", None
        self._hold_start = now + countdown_s
        self._hold_end = self._hold_start + hold_s
        self._now = now
        self._first = None
        self._sum_rot = torch.zeros(NUM_SENSORS, 3, 3, dtype=_DT)
        self._sum_acc = torch.zeros(NUM_SENSORS, 3, dtype=_DT)
        self._n = 0
        self._max_turn = 0.0

    def cancel(self) -> None:
        self.state, self.reason = CalibrationState.NONE, ""

    @property
    def remaining_s(self) -> float:
        """Seconds left in the current phase (countdown or hold), at the last time seen."""
        if self.state == CalibrationState.COUNTDOWN:
            return max(0.0, self._hold_start - self._now)
        if self.state == CalibrationState.HOLDING:
            return max(0.0, self._hold_end - self._now)
        return 0.0

    @property
    def max_turn_deg(self) -> float:
        """The largest rotation of any sensor since the hold began (what the threshold tests)."""
        return math.degrees(self._max_turn)

    def push(self, ori, acc, now: float, degraded: bool = False) -> str:
        """One frame of raw (uncalibrated) ``ori`` (6, 4 | 3, 3), ``acc`` (6, 3); returns the
        state. Degraded frames (a site held) are not averaged in."""
        self._now = now
        if self.state == CalibrationState.COUNTDOWN and now >= self._hold_start:
            self.state = CalibrationState.HOLDING
        if self.state != CalibrationState.HOLDING:
            return self.state
        if now >= self._hold_end:
            return self._finish()
        if degraded:
            return self.state
        rot = _as_rotations(ori).to(_DT)
        a = torch.as_tensor(np.asarray(acc) if not isinstance(acc, Tensor) else acc, dtype=_DT)
        if not (bool(torch.isfinite(rot).all()) and bool(torch.isfinite(a).all())):
            return self.state
        if self._first is None:
            self._first = rot
        turn = float(R.rotation_angle(self._first, rot).max())
        self._max_turn = max(self._max_turn, turn)
        if self._max_turn > math.radians(self.max_rotation_deg):
            self.state = CalibrationState.FAILED
            self.reason = (f"moved during the hold: a sensor turned {self.max_turn_deg:.1f} deg "
                           f"(limit {self.max_rotation_deg:g} deg)")
            return self.state
        self._sum_rot += rot
        self._sum_acc += a
        self._n += 1
        return self.state

    def _finish(self) -> str:
        if self._n < self.min_frames:
            self.state = CalibrationState.FAILED
            self.reason = f"only {self._n} complete frames during the hold (need {self.min_frames})"
            return self.state
        mean_rot = R.orthonormalize(self._sum_rot / self._n)  # chordal mean of each sensor
        g = site_rotations(self.pose)  # G_i, the root facing +Z
        # the body's rotation in the sensor world, as the heading sensor and its nominal
        # mounting imply it: R = H G M, so H = R M^T G^T
        k = self.heading_index
        implied_body = mean_rot[k] @ self.heading_mount.T @ g[k].T
        w = _yaw_matrix(-heading(implied_body))
        s = (w @ mean_rot).transpose(-1, -2) @ g
        offset = (self._sum_acc / self._n) @ w.T
        if float(offset.abs().max()) > MAX_ACC_OFFSET:  # a Calibration would refuse it
            self.state = CalibrationState.FAILED
            self.reason = (f"acceleration offset {float(offset.abs().max()):.0f} m/s^2 (limit "
                           f"{MAX_ACC_OFFSET:g}): does the input include gravity?")
            return self.state
        self.result = Calibration(w, s, offset, self.pose)
        self.state = CalibrationState.DONE
        return self.state
