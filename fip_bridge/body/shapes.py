"""Body shapes at run time: the shipped anny body table, FIP's skeleton and measurements.

FIP's body input is ``[sex (0 male, 1 female), height, arm length (wrist to armpit), leg
length (ankle to hip)]`` in metres, its skeleton input ``h0`` the 19x3 T-pose bone vectors
of the position joints. ``bodies.npz`` (built by ``fip_bridge.train.bodies`` from anny)
holds ~2,000 adult bodies in the model frame (Y up, +X left, +Z forward), T-posed, feet on
y = 0. This module reads it with numpy and torch only (no anny).
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import torch

from .joints import NUM_JOINTS, POSITION_JOINTS, skeleton_parent
from .kinematics import forward_kinematics

Tensor = torch.Tensor

DEFAULT_PATH = Path(__file__).resolve().parent / "data" / "bodies.npz"
MEASUREMENT_NAMES = ("sex", "height", "arm", "leg")
_H0_PARENTS = tuple(skeleton_parent(j) for j in POSITION_JOINTS)

# Calibration of measurements_from_joints, least-squares fitted on the shipped table
# (2,000 anny bodies; `python -m fip_bridge.train.bodies` reprints the fit):
# - ankle joint height above the floor = 0.0582 m + 0.0236 x leg length (0.069-0.088 m);
# - head top above the head joint = 0.0744 m + 0.0504 x head joint height above the floor
#   (0.142-0.167 m; anny's head joint sits at the skull base);
# - wrist-to-armpit = 0.9907 x (upper arm + forearm): the armpit crease lies ~9 cm below
#   and ~1 cm lateral of the shoulder joint. The residual follows BMI (corr. 0.8), which
#   joints cannot see, so a finer armpit model buys nothing.
# Recovery on the table: height mean 4 mm / max 12 mm, arm 6 / 19 mm, leg exact.
ANKLE_HEIGHT = (0.0582, 0.0236)
HEAD_TOP = (0.0744, 0.0504)
ARM_RATIO = 0.9907


def skeleton_h0(rest_joints: Tensor) -> Tensor:
    """FIP's skeleton ``h0`` (..., 19, 3): each position joint's T-pose offset from its
    skeleton parent (the root for hips and spine1), from rest joints (..., 24, 3)."""
    rest_joints = torch.as_tensor(rest_joints)
    return rest_joints[..., POSITION_JOINTS, :] - rest_joints[..., _H0_PARENTS, :]


def _bone(j: Tensor, a: int, b: int) -> Tensor:
    return (j[..., a, :] - j[..., b, :]).norm(dim=-1)


def measurements_from_joints(rest_joints: Tensor, sex, head_top=None) -> Tensor:
    """FIP's four measurements (..., 4) from any SMPL-24 T-pose skeleton (..., 24, 3), Y up.

    ``sex`` (0 male, 1 female) broadcasts against the batch; ``head_top`` (...), the y of
    the top of the head when known (a mesh), replaces the fitted head-top offset. The floor
    is found from the lowest ankle, so the skeleton need not stand on y = 0. Lengths are
    averaged over both sides.
    """
    j = torch.as_tensor(rest_joints)
    leg = (_bone(j, 1, 4) + _bone(j, 4, 7) + _bone(j, 2, 5) + _bone(j, 5, 8)) / 2
    arm = ARM_RATIO * (_bone(j, 16, 18) + _bone(j, 18, 20) + _bone(j, 17, 19) + _bone(j, 19, 21)) / 2
    floor = torch.minimum(j[..., 7, 1], j[..., 8, 1]) - (ANKLE_HEIGHT[0] + ANKLE_HEIGHT[1] * leg)
    head = j[..., 15, 1] - floor
    if head_top is None:
        height = head + HEAD_TOP[0] + HEAD_TOP[1] * head
    else:
        height = torch.as_tensor(head_top, dtype=j.dtype) - floor
    sex = torch.as_tensor(sex, dtype=j.dtype).expand_as(leg)
    return torch.stack((sex, height, arm, leg), dim=-1)


def pose_vertices(rest_joints: Tensor, rest_verts: Tensor, weights: Tensor,
                  local_rot: Tensor, root_pos: Tensor | None = None) -> Tensor:
    """Linear-blend skinning of T-pose vertices with SMPL-24 rotations.

    ``rest_joints`` (..., 24, 3) and ``rest_verts`` (..., V, 3) of one body (T-pose),
    ``weights`` (V, 24), ``local_rot`` (..., 24, 3, 3) relative to the T-pose, ``root_pos``
    (..., 3) as in :func:`fip_bridge.body.kinematics.forward_kinematics`. Returns (..., V, 3).
    """
    glob, pos = forward_kinematics(local_rot, rest_joints, root_pos)
    # joint j moves a point x to G_j (x - J_j) + p_j; blend the affine maps per vertex
    trans = pos - (glob @ rest_joints.expand(pos.shape)[..., None])[..., 0]
    w = weights.to(glob)
    rot = torch.einsum("vj,...jab->...vab", w, glob)
    off = torch.einsum("vj,...ja->...va", w, trans)
    return (rot @ rest_verts[..., None])[..., 0] + off


class BodyTable:
    """The body table: per body sex, measurements, T-pose SMPL-24 joints, anny phenotype,
    and (when present) a fixed vertex subset for the Mesh metric."""

    def __init__(self, arrays: dict[str, np.ndarray]):
        f = lambda k: torch.from_numpy(np.asarray(arrays[k], dtype=np.float32))
        self.sex = torch.from_numpy(np.asarray(arrays["sex"]).astype(np.int64))
        self.measurements = f("measurements")
        self.rest_joints = f("rest_joints")
        self.phenotypes = f("phenotypes") if "phenotypes" in arrays else None
        self.phenotype_labels = tuple(str(s) for s in arrays.get("phenotype_labels", ()))
        self.bmi = f("bmi") if "bmi" in arrays else None
        self.age_years = f("age_years") if "age_years" in arrays else None
        self.has_mesh = "mesh_coeffs" in arrays
        if self.has_mesh:
            self.mesh_vertex_ids = torch.from_numpy(np.asarray(arrays["mesh_vertex_ids"]).astype(np.int64))
            self.mesh_weights = f("mesh_weights")
            self._mesh_mean, self._mesh_basis = f("mesh_mean"), f("mesh_basis")
            self._mesh_coeffs = f("mesh_coeffs")
        n = len(self.sex)
        if self.measurements.shape != (n, 4) or self.rest_joints.shape != (n, NUM_JOINTS, 3):
            raise ValueError("inconsistent body table")

    @classmethod
    def load(cls, path: str | Path | None = None) -> "BodyTable":
        with np.load(DEFAULT_PATH if path is None else path, allow_pickle=False) as z:
            return cls({k: z[k] for k in z.files})

    def __len__(self) -> int:
        return len(self.sex)

    @property
    def h0(self) -> Tensor:
        """(N, 19, 3) FIP skeletons."""
        return skeleton_h0(self.rest_joints)

    def sample(self, n: int, generator: torch.Generator | None = None) -> Tensor:
        """``n`` body indices drawn uniformly with replacement."""
        return torch.randint(len(self), (n,), generator=generator)

    def rest_vertices(self, index=None) -> Tensor:
        """T-pose positions (..., V, 3) of the mesh subset for body ``index`` (all if None),
        decoded from the stored PCA (worst error ~0.5 mm)."""
        if not self.has_mesh:
            raise ValueError("this body table has no mesh subset")
        c = self._mesh_coeffs if index is None else self._mesh_coeffs[index]
        return self._mesh_mean + torch.tensordot(c, self._mesh_basis, dims=1)

    def nearest(self, measurements) -> Tensor:
        """Index (...) of the body of the same sex nearest to ``measurements`` (..., 4), in
        height/arm/leg scaled by the table's spread of each."""
        m = torch.as_tensor(measurements, dtype=torch.float32)
        scale = self.measurements[:, 1:].std(dim=0)
        d = (((m[..., None, 1:] - self.measurements[:, 1:]) / scale) ** 2).sum(-1)
        other_sex = (m[..., None, 0].round() != self.measurements[:, 0]).to(d)
        return (d + 1e6 * other_sex).argmin(dim=-1)


@functools.lru_cache(maxsize=1)
def default_table() -> BodyTable:
    """The shipped table, loaded once."""
    return BodyTable.load()


def nearest_body(measurements, table: BodyTable | None = None) -> Tensor:
    """Index of the table body nearest to ``measurements`` [sex, height, arm, leg] (same sex)."""
    return (default_table() if table is None else table).nearest(measurements)
