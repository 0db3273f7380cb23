"""FIP's input normalisation: every sensor expressed in the root (pelvis) sensor's frame.

For the five non-root sensors ``i`` (FIP's order, the pelvis ``ROOT_SENSOR`` left out):

    a_i' = R_root^T (a_i - a_root) / acc_scale        R_i' = R_root^T R_i

so the features are invariant to where the performer stands and which way they face; the
root's own orientation is returned separately (the pose is rotated by it afterwards).

Feature layout, ``(..., 5, 12)``: per sensor ``[a'_x, a'_y, a'_z, R'_00, R'_01, R'_02,
R'_10, R'_11, R'_12, R'_20, R'_21, R'_22]``, i.e. the acceleration then the rotation
matrix flattened row-major. Flatten the last two dims for the network's 60 inputs.
Works on whole clips ``(T, 6, ...)`` and on single frames ``(6, ...)`` alike (any leading
dims), since the server calls it per frame.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from ..body.joints import NUM_SENSORS, ROOT_SENSOR
from .synthesis import check_imu

Tensor = torch.Tensor

ACC_SCALE = 30.0  # FIP's reference code divides root-relative accelerations by 30 m/s^2
FEATURES_PER_SENSOR = 12
NON_ROOT_SENSORS: tuple[int, ...] = tuple(i for i in range(NUM_SENSORS) if i != ROOT_SENSOR)
_NON_ROOT = torch.tensor(NON_ROOT_SENSORS)
_NON_ROOT_NP = np.array(NON_ROOT_SENSORS)


class NormalizedImu(NamedTuple):
    x: Tensor         # (..., 5, 12) network input, layout in the module docstring
    root_ori: Tensor  # (..., 3, 3) global orientation of the root sensor


def normalize(ori: Tensor, acc: Tensor, acc_scale: float = ACC_SCALE) -> NormalizedImu:
    """``ori (..., 6, 3, 3)``, ``acc (..., 6, 3)`` (global) -> ``(x (..., 5, 12), R_root)``.

    Raises ValueError on a shape mismatch or a non-finite input (a NaN reaching the
    recurrent state would poison every later frame).
    """
    check_imu(ori, acc, time_axis=False)
    return normalize_unchecked(ori, acc, acc_scale)


def normalize_unchecked(ori: Tensor, acc: Tensor, acc_scale: float = ACC_SCALE) -> NormalizedImu:
    """:func:`normalize` without its checks, for graphs traced for export (a check on the
    values cannot be traced); the caller guards against non-finite input."""
    idx = _NON_ROOT.to(ori.device)
    root = ori[..., ROOT_SENSOR, :, :]
    root_t = root.transpose(-1, -2)
    rel_acc = acc.index_select(-2, idx) - acc[..., ROOT_SENSOR:ROOT_SENSOR + 1, :]
    a = (root_t[..., None, :, :] @ rel_acc[..., None])[..., 0] / acc_scale
    r = root_t[..., None, :, :] @ ori.index_select(-3, idx)
    x = torch.cat((a, r.flatten(-2)), dim=-1)
    return NormalizedImu(x=x, root_ori=root)


def root_sensor(ori: Tensor, acc: Tensor, acc_scale: float = ACC_SCALE) -> Tensor:
    """The root sensor as TransPose feeds it (the peer, ``model/transpose.py``): ``ori (...,
    6, 3, 3)``, ``acc (..., 6, 3)`` (global) -> ``(..., 12)``: its acceleration in its own
    frame, ``R_root^T a_root / acc_scale``, then its global rotation flattened row-major.
    FIP needs neither (its input is root-relative); TransPose's input carries both."""
    root = ori[..., ROOT_SENSOR, :, :]
    a = (root.transpose(-1, -2) @ acc[..., ROOT_SENSOR, :, None])[..., 0] / acc_scale
    return torch.cat((a, root.flatten(-2)), dim=-1)


def normalize_np(ori: np.ndarray, acc: np.ndarray, acc_scale: float = ACC_SCALE):
    """:func:`normalize` on numpy arrays for the server's per-frame path, no checks (its
    inputs are already checked sample by sample): ``ori (..., 6, 3, 3)``, ``acc (..., 6, 3)``
    -> ``(x (..., 5, 12), R_root (..., 3, 3))``."""
    root = ori[..., ROOT_SENSOR, :, :]
    root_t = np.swapaxes(root, -1, -2)[..., None, :, :]
    rel = acc[..., _NON_ROOT_NP, :] - acc[..., ROOT_SENSOR:ROOT_SENSOR + 1, :]
    a = (root_t @ rel[..., None])[..., 0] / acc_scale
    r = root_t @ ori[..., _NON_ROOT_NP, :, :]
    return np.concatenate((a, r.reshape(r.shape[:-2] + (9,))), axis=-1), root
