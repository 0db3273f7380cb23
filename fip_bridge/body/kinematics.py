"""Forward kinematics and global/local rotation conversions for any joint tree.

Rotations follow ``fip_bridge.body.rotations`` (column vectors, local-to-parent). A tree is
a tuple of parent indices with each parent listed before its children; the SMPL-24 tree is
the default, and the motion importers use the same functions on their source skeletons.
"""

from __future__ import annotations

import functools
from typing import Sequence

import numpy as np
import torch

from .joints import PARENTS

Tensor = torch.Tensor


def local_to_global(local_rot: Tensor, parents: Sequence[int] = PARENTS) -> Tensor:
    """``(..., J, 3, 3)`` local rotations to global ones, ``G_j = G_parent(j) @ L_j``."""
    out = [local_rot[..., 0, :, :]]
    for j in range(1, len(parents)):
        out.append(out[parents[j]] @ local_rot[..., j, :, :])
    return torch.stack(out, dim=-3)


def global_to_local(global_rot: Tensor, parents: Sequence[int] = PARENTS) -> Tensor:
    """Inverse of :func:`local_to_global`, ``L_j = G_parent(j)^T @ G_j``."""
    par = torch.as_tensor([max(p, 0) for p in parents], device=global_rot.device)
    parent_rot = global_rot.index_select(-3, par).transpose(-1, -2)
    local = parent_rot @ global_rot
    return torch.cat((global_rot[..., :1, :, :], local[..., 1:, :, :]), dim=-3)


def rest_offsets(rest_joints: Tensor, parents: Sequence[int] = PARENTS) -> Tensor:
    """Bone vectors of a rest pose: joint minus parent (the root keeps its position)."""
    par = torch.as_tensor([max(p, 0) for p in parents], device=rest_joints.device)
    off = rest_joints - rest_joints.index_select(-2, par)
    return torch.cat((rest_joints[..., :1, :], off[..., 1:, :]), dim=-2)


def forward_kinematics(
    rot: Tensor,
    rest_joints: Tensor,
    root_pos: Tensor | None = None,
    parents: Sequence[int] = PARENTS,
    rotations_are_global: bool = False,
) -> tuple[Tensor, Tensor]:
    """Pose a rest skeleton.

    ``rot`` (..., J, 3, 3) are local rotations (or global with ``rotations_are_global``)
    relative to the rest pose ``rest_joints`` (..., J, 3). ``root_pos`` (..., 3) places the
    root; without it the root stays at its rest position. Returns (global rotations,
    joint positions (..., J, 3)).
    """
    glob = rot if rotations_are_global else local_to_global(rot, parents)
    off = rest_offsets(rest_joints, parents)
    off = off.expand(glob.shape[:-2] + (3,))
    pos = [off[..., 0, :] if root_pos is None else root_pos.expand(off[..., 0, :].shape)]
    for j in range(1, len(parents)):
        p = parents[j]
        pos.append(pos[p] + (glob[..., p, :, :] @ off[..., j, :, None])[..., 0])
    return glob, torch.stack(pos, dim=-2)


@functools.lru_cache(maxsize=8)
def bone_chains(parents: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """``(parent of each non-root joint, A (J, J - 1))`` with ``A[j, b - 1] = 1`` when bone
    ``b`` (joint b's offset) lies on the chain from the root to joint ``j``."""
    a = np.zeros((len(parents), len(parents) - 1), np.float32)
    for j in range(1, len(parents)):
        k = j
        while k > 0:
            a[j, k - 1] = 1.0
            k = parents[k]
    return np.array([max(p, 0) for p in parents[1:]]), a


def joint_positions_np(glob: np.ndarray, offsets: np.ndarray, root: np.ndarray,
                       parents: Sequence[int] = PARENTS) -> np.ndarray:
    """:func:`forward_kinematics`'s positions from global rotations, numpy, batched, with no
    per-joint loop: every bone ``G_parent(j) off_j`` at once, then each joint sums the bones
    down its chain (one matmul). ``glob (..., J, 3, 3)``, ``offsets (..., J, 3)`` (from
    :func:`rest_offsets`), ``root (..., 3)`` -> ``(..., J, 3)``."""
    par, chain = bone_chains(tuple(parents))
    bones = (glob[..., par, :, :] @ offsets[..., 1:, :, None])[..., 0]
    return root[..., None, :] + chain.astype(bones.dtype) @ bones
