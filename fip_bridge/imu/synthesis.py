"""Virtual IMUs from SMPL-24 motion: orientations, mounting points and accelerations.

One code path for training data, evaluation data and the server's replay source. The six
sites and their mounting come from ``fip_bridge.body.joints`` (FIP's sensor order, the
pelvis last). Shapes carry any leading batch dimensions before time ``T``:
``global_rot (..., T, 24, 3, 3)``, ``joint_pos (..., T, 24, 3)``.

Accelerations are the peers' finite difference of the sensor positions (see
``shared/docs/fip-reference.md``, IMU synthesis): global frame, gravity-free, m/s^2.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from ..body.joints import (
    NUM_JOINTS, NUM_SENSORS, SENSOR_DISTAL, SENSOR_FRACTION, SENSOR_SEGMENT, SENSOR_SURFACE,
)

Tensor = torch.Tensor

_SEGMENT = torch.tensor(SENSOR_SEGMENT)
_DISTAL = torch.tensor(SENSOR_DISTAL)


class ImuClip(NamedTuple):
    """Clean synthetic IMU data of one clip (or a batch of clips)."""

    ori: Tensor  # (..., T, 6, 3, 3) global sensor orientation (= its segment's rotation)
    acc: Tensor  # (..., T, 6, 3) global, gravity-free acceleration, m/s^2
    pos: Tensor  # (..., T, 6, 3) global sensor position, metres


def check_finite(name: str, t: Tensor) -> None:
    """Raise a ValueError naming ``name`` if ``t`` holds NaN or inf.

    A NaN in one frame would otherwise spread silently through the finite differences and
    the recurrent network's state, so every entry point of this layer refuses it.
    """
    if not bool(torch.isfinite(t).all()):
        bad = (~torch.isfinite(t)).nonzero()
        raise ValueError(
            f"{name} contains {bad.shape[0]} non-finite value(s) (NaN/inf), first at index "
            f"{tuple(bad[0].tolist())} of shape {tuple(t.shape)}"
        )


def _check_shape(name: str, t: Tensor, tail: tuple[int, ...], min_dim: int) -> None:
    if t.dim() < min_dim or tuple(t.shape[-len(tail):]) != tail:
        raise ValueError(f"{name} must have shape (..., {', '.join(map(str, tail))}), "
                         f"got {tuple(t.shape)}")


def check_imu(ori: Tensor, acc: Tensor, time_axis: bool) -> None:
    """Shapes ``ori (..., [T,] 6, 3, 3)`` and ``acc`` matching, all finite."""
    _check_shape("ori", ori, (NUM_SENSORS, 3, 3), 4 if time_axis else 3)
    if tuple(acc.shape) != tuple(ori.shape[:-1]):
        raise ValueError(f"acc must have shape {tuple(ori.shape[:-1])} to match ori, "
                         f"got {tuple(acc.shape)}")
    check_finite("ori", ori)
    check_finite("acc", acc)


def sensor_orientations(global_rot: Tensor) -> Tensor:
    """``(..., 24, 3, 3)`` global joint rotations -> ``(..., 6, 3, 3)`` sensor orientations.

    A sensor's orientation is the global rotation of the segment it sits on.
    """
    _check_shape("global_rot", global_rot, (NUM_JOINTS, 3, 3), 3)
    return global_rot.index_select(-3, _SEGMENT.to(global_rot.device))


def sensor_positions(global_rot: Tensor, joint_pos: Tensor) -> Tensor:
    """Mounting points ``(..., 6, 3)``.

    A point ``SENSOR_FRACTION`` of the way from the segment's joint to its distal joint,
    plus the ``SENSOR_SURFACE`` offset (given in the segment's rest frame) rotated by the
    segment's global rotation. Head and pelvis have fraction 0: offset from the joint.
    """
    _check_shape("joint_pos", joint_pos, (NUM_JOINTS, 3), 2)
    rot = sensor_orientations(global_rot)
    dev = joint_pos.device
    seg = joint_pos.index_select(-2, _SEGMENT.to(dev))
    dist = joint_pos.index_select(-2, _DISTAL.to(dev))
    frac = joint_pos.new_tensor(SENSOR_FRACTION)[:, None]
    surface = rot.new_tensor(SENSOR_SURFACE)
    return seg + frac * (dist - seg) + (rot @ surface[..., None])[..., 0]


def synthesize_acceleration(pos: Tensor, fps: float = 60.0, n: int = 4) -> Tensor:
    """Second finite difference of positions ``(..., T, S, 3)`` -> accelerations, same shape.

    ``a[t] = (p[t-n] + p[t+n] - 2 p[t]) * fps^2 / n^2`` where ``n <= t < T-n``; the frames
    nearer the ends use ``n = 1``, and the very first and last frames copy their neighbour
    (a second difference needs both sides). Clips shorter than 3 frames give zeros. The
    wide stencil (n = 4: 133 ms at 60 Hz) smooths like a real sensor's low-pass filter
    instead of amplifying frame-level jitter of the mocap.
    """
    _check_shape("pos", pos, (3,), 3)
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    if fps <= 0:
        raise ValueError(f"fps must be positive, got {fps}")
    check_finite("pos", pos)
    T = pos.shape[-3]
    acc = torch.zeros_like(pos)
    if T < 3:
        return acc
    f2 = float(fps) ** 2
    acc[..., 1:-1, :, :] = (pos[..., :-2, :, :] + pos[..., 2:, :, :]
                            - 2.0 * pos[..., 1:-1, :, :]) * f2
    if n > 1 and T > 2 * n:
        acc[..., n:T - n, :, :] = (pos[..., :-2 * n, :, :] + pos[..., 2 * n:, :, :]
                                   - 2.0 * pos[..., n:T - n, :, :]) * (f2 / n ** 2)
    acc[..., 0, :, :] = acc[..., 1, :, :]
    acc[..., -1, :, :] = acc[..., -2, :, :]
    return acc


def synthesize_imu(global_rot: Tensor, joint_pos: Tensor, fps: float = 60.0,
                   n: int = 4) -> ImuClip:
    """Clean virtual IMUs of a posed SMPL-24 clip.

    ``global_rot (..., T, 24, 3, 3)`` and ``joint_pos (..., T, 24, 3)`` (model frame,
    metres) -> :class:`ImuClip` with ``ori (..., T, 6, 3, 3)``, ``acc`` and ``pos``
    ``(..., T, 6, 3)``. No noise: apply ``fip_bridge.imu.corruption.corrupt`` after.
    """
    _check_shape("global_rot", global_rot, (NUM_JOINTS, 3, 3), 4)
    _check_shape("joint_pos", joint_pos, (NUM_JOINTS, 3), 3)
    if global_rot.shape[:-3] != joint_pos.shape[:-2]:
        raise ValueError(f"global_rot {tuple(global_rot.shape)} and joint_pos "
                         f"{tuple(joint_pos.shape)} disagree on the leading (..., T) dims")
    check_finite("global_rot", global_rot)
    check_finite("joint_pos", joint_pos)
    ori = sensor_orientations(global_rot)
    pos = sensor_positions(global_rot, joint_pos)
    acc = synthesize_acceleration(pos, fps=fps, n=n)
    return ImuClip(ori=ori, acc=acc, pos=pos)
