"""The frame's stages in numpy, for the runners without a frame graph (eager, fast, the
TransPose peer): the same maths as ``frame_graph.FrameGraph``, for all performers at once,
one array operation per stage (no per-joint or per-site Python)."""

from __future__ import annotations

import numpy as np
import torch

from ..body import rotations as R
from ..body.joints import WORLD_SOURCE
from ..body.kinematics import joint_positions_np
from ..imu.normalization import normalize_np, root_sensor

_SRC = np.array(WORLD_SOURCE)


def calibrated(ori_q: np.ndarray, acc: np.ndarray, w, wt, s, o):
    """``Calibration.apply`` for the batch: ``W R S`` and ``W a - o`` (the engine's stacked
    terms: ``w (B, 1, 3, 3)``, ``wt`` its transpose per row, ``s (B, 6, 3, 3)``, ``o (B, 6, 3)``)."""
    return w @ R.quat_to_matrix_np(ori_q) @ s, acc @ wt - o


def model_inputs(ori: np.ndarray, acc: np.ndarray, wants_root: bool):
    """-> (the runner's ``step`` arguments, the root's world rotation ``(B, 3, 3)``): FIP's
    root-relative ``x (B, 5, 12)``, and for the TransPose peer the root sensor too. A
    non-finite row (which checked samples cannot give) is zeroed: NaN must never reach the
    recurrent state."""
    x, root_ori = normalize_np(ori, acc)
    bad = ~np.isfinite(x).all(axis=(1, 2))
    if bad.any():
        x[bad], root_ori[bad] = 0.0, np.eye(3, dtype=np.float32)
    args = (torch.from_numpy(x),)
    if wants_root:
        root = root_sensor(torch.from_numpy(ori), torch.from_numpy(acc))
        root[torch.from_numpy(bad)] = 0.0
        args += (root,)
    return args, root_ori


def kinematics(root_ori, glob, local, root, offsets):
    """World rotations (``R_root G``, unestimated joints turning with their parent),
    positions down the chains, quaternions of both, and which rows are usable."""
    world = root_ori[:, None] @ glob[:, _SRC]
    world[:, 0] = root_ori
    pos = joint_positions_np(world, offsets, root)
    local = local.copy()
    local[:, 0] = root_ori
    quats = R.matrix_to_quat_np(np.stack((local, world)))
    # one check for the whole batch: finite positions, unit quaternions (NaN fails it)
    good = (np.abs((quats * quats).sum(-1) - 1.0) < 1e-3).all(axis=(0, 2))
    good &= np.isfinite(pos).all(axis=(1, 2))
    return quats[0], quats[1], pos, good
