"""Each output target's coordinate convention, as one table: the basis from the model frame,
the length scale and the quaternion layout. Encoders convert through :func:`positions` and
:func:`quats` only; no encoder flips signs of its own.

A target frame is ``p_target = scale * B @ p_model`` with ``B`` a rotation or a reflection
(a handedness change). Rotations then map as ``B R B^T`` (``body.frames.change_basis_rotations``),
which for a quaternion (w, v) is ``(w, det(B) B v)``: the vector part turns like an axis.
The bases come from ``fip_bridge.body.frames`` (Unity's is its mirror of X); the table is
checked against frames.py in the tests.

| target  | basis from the model frame (+X left, +Y up, +Z forward, right-handed) | scale | quaternion |
|---------|----------------------------------------------------|------|------|
| model   | identity                                           | 1 m  | wxyz |
| unity   | mirror X: +X right, +Y up, +Z forward, left-handed (WebSocket, VMC, VRChat) | 1 m | wxyz (VMC sends xyzw) |
| godot   | identity: +Y up, a character faces +Z (glTF), right-handed | 1 m | wxyz |
| unreal  | +X forward, +Y right, +Z up, left-handed            | 100 (cm) | wxyz |
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import torch

from ..body import frames


@dataclass(frozen=True)
class Target:
    name: str
    basis: np.ndarray        # (3, 3) model frame -> target frame
    scale: float = 1.0       # metres -> target length unit
    quat_order: str = "wxyz"
    note: str = ""

    def __post_init__(self):
        b = np.asarray(self.basis, dtype=np.float64)
        if b.shape != (3, 3) or not np.allclose(b @ b.T, np.eye(3)):
            raise ValueError(f"{self.name}: the basis must be orthonormal")
        object.__setattr__(self, "basis", b)

    @functools.cached_property  # read per frame: computed once
    def det(self) -> float:
        return float(np.linalg.det(self.basis))

    @functools.cached_property
    def diagonal(self) -> np.ndarray | None:
        """The basis's diagonal when it is diagonal (sign flips: the per-frame fast path)."""
        d = np.diag(self.basis)
        return d.copy() if np.array_equal(np.diag(d), self.basis) else None


_UNITY = frames.model_to_unity_position(torch.eye(3, dtype=torch.float64)).numpy()
TARGETS: dict[str, Target] = {t.name: t for t in (
    Target("model", np.eye(3), note="SMPL's frame, as the model computes"),
    Target("unity", _UNITY, note="Unity: left-handed, Y up (WebSocket clients, VMC, VRChat)"),
    Target("godot", np.eye(3), note="Godot: right-handed, Y up; glTF characters face +Z"),
    Target("unreal", np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]), 100.0,
           note="Unreal: left-handed, Z up, X forward, centimetres"),
)}


def target(name: str) -> Target:
    if name not in TARGETS:
        raise ValueError(f"unknown convention {name!r}; known: {', '.join(TARGETS)}")
    return TARGETS[name]


def positions(p: np.ndarray, name: str) -> np.ndarray:
    """(..., 3) model-frame points (float64) in target ``name``; ``+ 0.0`` turns -0.0 to 0.0."""
    t = target(name)
    d = t.diagonal
    out = p * d if d is not None else p @ t.basis.T
    return (out * t.scale if t.scale != 1.0 else out) + 0.0


def quats(q: np.ndarray, name: str) -> np.ndarray:
    """(..., 4) unit wxyz model-frame quaternions (float64) as wxyz in target ``name``'s basis
    (``quat_order`` says how that target's wire lays them out)."""
    t = target(name)
    d = t.diagonal
    if d is not None:
        sign = np.concatenate(([1.0], t.det * d))
        return q * sign + 0.0
    v = (q[..., 1:] @ t.basis.T) * t.det
    return np.concatenate((q[..., :1], v), axis=-1) + 0.0


def wire_order(q: np.ndarray, name: str) -> np.ndarray:
    """wxyz -> the target's quaternion layout."""
    return q[..., [1, 2, 3, 0]] if target(name).quat_order == "xyzw" else q
