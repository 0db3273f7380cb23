"""The frame SlimeVR trackers send acceleration in (packets 4 and 23), worked out from the
firmware's source, and the ``slimevr`` input's ``acc_frame`` and ``imu_rotation`` options.

Checked against SlimeVR-Tracker-ESP:

- ``src/sensors/sensor.h``: ``sensorOffset = Quat(Vector3(0, 0, 1), rotation)``, ``o``: a turn
  about the IMU's Z by the board's ``IMU_ROTATION``; ``src/consts.h``: DEG_0 = 0,
  DEG_90 = -pi/2, DEG_180 = pi, DEG_270 = pi/2; ``src/defines.h`` and the board defaults set
  ``IMU_ROTATION DEG_270``.
- ``src/sensors/sensor.cpp``: ``setFusedRotation`` sends ``r * o`` (``r`` the fusion's IMU ->
  world rotation), so a vector ``v_imu`` in the IMU's axes is ``o^-1 v_imu o`` in the
  rotation's frame. ``setAcceleration``: released firmware (PROTOCOL_VERSION 21 and older)
  stores the IMU-axes acceleration as read; master since SlimeVR-Tracker-ESP pull request 480
  (PROTOCOL_VERSION 22) applies ``sensorOffset.sandwich``, ``o a o^-1`` (``lib/math/quat.cpp``).

So to bring the wire acceleration into the rotation's frame, turn it about Z by:

| ``acc_frame`` | the sender | turn |
|---|---|---|
| ``imu`` | released firmware, protocol <= 21: IMU axes | o^-1: -90 deg for DEG_270 |
| ``offset`` | firmware master, protocol 22: ``o a_imu o^-1`` | o^-2: 180 deg for DEG_270 |
| ``rotation`` | already in the rotation's frame (SlimeVR-Server's reading of protocol 22) | none |
| ``auto`` (default) | ``imu`` below protocol 22, ``offset`` from 22 | |

SlimeVR-Server (``TrackersUDPServer.kt``; pull request 1706) turns protocol < 22 by -90 deg,
as ``imu`` with DEG_270 does, and takes protocol 22 as already in the rotation's frame, which
the firmware's maths above says it is not (off by 2 * IMU_ROTATION).
"""

from __future__ import annotations

import math

ACC_FRAMES = ("auto", "imu", "offset", "rotation")
FIXED_PROTOCOL = 22        # the first protocol whose firmware applies sensorOffset to acceleration
# IMU_ROTATION by its name's number (DEG_<n>) -> radians about Z, as src/consts.h defines them.
IMU_ROTATIONS = {0: 0.0, 90: -math.pi / 2, 180: math.pi, 270: math.pi / 2}
DEFAULT_IMU_ROTATION = 270


def check_acc_frame(v):
    if v not in ACC_FRAMES:
        raise ValueError(f"expected one of {', '.join(ACC_FRAMES)} (the frame the tracker "
                         f"sends acceleration in; auto: by protocol version), got {v!r}")
    return v


def check_imu_rotation(v):
    if isinstance(v, bool) or v not in IMU_ROTATIONS:
        raise ValueError("expected the board's IMU_ROTATION as the number of its name, "
                         f"0, 90, 180 or 270 (DEG_270 is the firmware's default), got {v!r}")
    return v


def acc_turn(acc_frame: str, protocol: int, imu_rotation: int = DEFAULT_IMU_ROTATION):
    """The 3x3 turn (rows, Python floats) taking a tracker's wire acceleration into its
    rotation's frame. Built once per handshake with ``rotations.axis_angle_to_matrix``."""
    check_acc_frame(acc_frame)
    if acc_frame == "auto":
        acc_frame = "imu" if protocol < FIXED_PROTOCOL else "offset"
    times = {"imu": 1, "offset": 2, "rotation": 0}[acc_frame]
    import torch   # here, not at import: senders that only encode start fast

    from ...body import rotations
    angle = -times * IMU_ROTATIONS[check_imu_rotation(imu_rotation)]
    m = rotations.axis_angle_to_matrix(torch.tensor([0.0, 0.0, angle], dtype=torch.float64))
    # multiples of 90 deg: every entry is exactly -1, 0 or 1; rounding drops the float noise
    return tuple(tuple(float(round(v)) for v in row) for row in m.tolist())


def turn(m, v) -> tuple:
    """``m @ v`` on Python floats (per sample; torch costs tens of microseconds a call)."""
    x, y, z = v
    return tuple(r[0] * x + r[1] * y + r[2] * z for r in m)
