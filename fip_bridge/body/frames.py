"""Coordinate frames and the one place where conventions are converted.

The model frame (SMPL's): right-handed, metres, +Y up, +X to the subject's left, +Z the
direction the subject faces in its rest pose.

Unity: left-handed, metres, +Y up, +Z forward, +X to the right of an avatar facing +Z.
An avatar in the model frame facing +Z has its left at +X, so going to Unity mirrors X:
positions ``(-x, y, z)``, rotation matrices ``M R M`` with ``M = diag(-1, 1, 1)``, which
for quaternions (w, x, y, z) is ``(w, x, -y, -z)``.
"""

from __future__ import annotations

import torch

Tensor = torch.Tensor

_MIRROR_X = (-1.0, 1.0, 1.0)

# anny (MakeHuman): metres, +Z up, the body faces -Y, +X is the subject's left.
ANNY_TO_MODEL = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
# A Z-up right-handed sensor world (most IMUs, SlimeVR, Xsens) to Y-up: -90 deg about X.
ZUP_TO_YUP = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def model_to_unity_position(p: Tensor) -> Tensor:
    return p * p.new_tensor(_MIRROR_X)


def model_to_unity_matrix(r: Tensor) -> Tensor:
    m = r.new_tensor(_MIRROR_X)
    return r * m[:, None] * m[None, :]


# A left-right mirror image of a motion in the model frame is the same reflection of X
# (with the left and right joints swapped: ``joints.MIRROR_JOINTS``).
mirror_x_position = model_to_unity_position
mirror_x_matrix = model_to_unity_matrix


def model_to_unity_quat(q: Tensor) -> Tensor:
    """wxyz in the model frame to wxyz in Unity's frame (Unity's constructor takes x, y, z, w)."""
    return q * q.new_tensor([1.0, 1.0, -1.0, -1.0])


# Mirroring is its own inverse.
unity_to_model_position = model_to_unity_position
unity_to_model_matrix = model_to_unity_matrix
unity_to_model_quat = model_to_unity_quat


def change_basis_points(basis: Tensor, p: Tensor) -> Tensor:
    """Express points given in one frame in another: ``basis @ p``."""
    return p @ basis.to(p).T


def change_basis_rotations(basis: Tensor, r: Tensor) -> Tensor:
    """Express rotations given in one frame in another: ``basis @ R @ basis^T``."""
    b = basis.to(r)
    return b @ r @ b.T
