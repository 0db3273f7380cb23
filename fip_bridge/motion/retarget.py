"""Retargeting a source skeleton's motion onto the SMPL-24 tree.

Output rotations are SMPL-style: relative to a T-pose, so identity local rotations give the
T-pose of ``canonical_tpose()``. The method, per SMPL joint ``j``:

1. ``j`` takes the rotation of one source joint (``rs``) and its position from a source
   joint, an End Site, or a point between two joints (a joint map, ``maps/*.json`` or the
   user's own file).
2. One constant per joint, ``A_j``, says how the source bone sits in the body's T-pose.
   It is found from the body's geometry over the clip (``motion.canonical``: the upright
   trunk, the knees' and elbows' hinges), never from the rig's reference pose, so the same
   motion gives the same labels whatever rig it was exported from; a joint map may still
   fix the constants for an odd rig (``"rest": {"rotations": ...}``).
3. Every frame: ``G_j(t) = fix(t) @ G_rs(t) @ A_j^T``, where ``fix`` (the smallest rotation
   between predicted and actual bone direction) only acts where a source chain between two
   mapped joints bends.

The subject's own rest skeleton comes out too, read from a reference pose (the zero pose,
or for rest ``"auto"`` the clip's most upright frame) with the source's bone lengths, so
forward kinematics of the result reproduces the source's joint positions (see ``fidelity``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
import torch

from ..body import joints as J
from ..body import kinematics as K
from ..body import rotations as R
from .canonical import canonical_frames
from .source import SourceMotion

Tensor = torch.Tensor
_UP = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)

# Corpora sharing one rig share one map.
_CORPUS_MAP = {"bandai-1": "bandai", "bandai-2": "bandai", "cmu-dance": "cmu-bvh"}


@dataclass
class JointMap:
    name: str
    joints: dict            # SMPL joint name -> "src", "src/end", {"between": [a, b], "t": x}, None
    rest: object = "zero"   # "zero", "auto" (automap: upright zero pose or frame), {"frame": k}
    description: str = ""

    @classmethod
    def load(cls, path: str | Path) -> "JointMap":
        return cls.from_dict(json.loads(Path(path).read_text()), str(path), Path(path).stem)

    @classmethod
    def from_dict(cls, raw: dict, where: str, name: str = "custom") -> "JointMap":
        missing = [n for n in J.JOINT_NAMES if n not in raw.get("joints", {})]
        if missing:
            raise ValueError(f"{where}: joint map lacks SMPL joints {missing}")
        if raw["joints"].get("pelvis") in (None, ""):
            raise ValueError(f"{where}: the pelvis must map to a source joint")
        return cls(raw.get("name", name), raw["joints"], raw.get("rest", "zero"),
                   raw.get("description", ""))

    @classmethod
    def builtin(cls, corpus: str) -> "JointMap":
        name = _CORPUS_MAP.get(corpus, corpus)
        ref = resources.files("fip_bridge.motion") / "maps" / f"{name}.json"
        if not ref.is_file():
            raise KeyError(f"no built-in joint map for corpus {corpus!r}; pass --joint-map FILE")
        with resources.as_file(ref) as p:
            return cls.load(p)

    @classmethod
    def for_source(cls, src: SourceMotion) -> "JointMap":
        """The corpus's built-in map, or else the first built-in map whose names the source
        has (one CMU BVH subject was converted with the ASF's bone names), or else one
        guessed from its joint names and tree (``automap``)."""
        names = [p.stem for p in sorted((Path(__file__).parent / "maps").glob("*.json"))]
        corpus = _CORPUS_MAP.get(src.meta.get("corpus", ""), src.meta.get("corpus", ""))
        have = set(src.joint_names)
        for name in sorted(names, key=lambda n: n != corpus):
            jmap = cls.builtin(name)
            if all(_fits(spec, have) for spec in jmap.joints.values()):
                return jmap
        from .automap import guess_map
        return cls.from_dict(guess_map(src), src.path)


def _fits(spec, have: set[str]) -> bool:
    if spec is None:
        return True
    parts = spec["between"] if isinstance(spec, dict) else [spec.split("/")[0]]
    return all(set(p.split("|")) & have for p in parts)


@dataclass
class Retargeted:
    """A clip on the SMPL-24 tree in the model frame, at ``fps``."""
    name: str
    local_rot: Tensor        # (T, 24, 3, 3) float32, relative to the T-pose
    root_pos: Tensor         # (T, 3) pelvis position, metres
    rest_joints: Tensor      # (24, 3) the subject's own T-pose skeleton, pelvis at origin
    fps: float
    meta: dict = field(default_factory=dict)


_tpose_cache: Tensor | None = None


def canonical_tpose() -> Tensor:
    """Mean T-pose of the shipped body table: the directions all rotations are relative to."""
    global _tpose_cache
    if _tpose_cache is None:
        from ..body.shapes import BodyTable
        rest = torch.as_tensor(BodyTable.load().rest_joints, dtype=torch.float64).mean(0)
        _tpose_cache = rest - rest[0]
    return _tpose_cache


def _kabsch(src: Tensor, dst: Tensor) -> Tensor:
    """Rotations R (...) minimising sum_i |R src_i - dst_i|^2 over vectors (..., N, 3)."""
    u, _, vh = torch.linalg.svd(src.transpose(-1, -2) @ dst)
    d = torch.sign(torch.det(vh.transpose(-1, -2) @ u.transpose(-1, -2)))
    fix = torch.diag_embed(torch.stack((torch.ones_like(d), torch.ones_like(d), d), dim=-1))
    return vh.transpose(-1, -2) @ fix @ u.transpose(-1, -2)


class _Resolver:
    """Turns a joint map into source indices and per-frame SMPL joint positions."""

    def __init__(self, src: SourceMotion, jmap: JointMap):
        self.src, self.index = src, {n: i for i, n in enumerate(src.joint_names)}
        self.rot_src: list[int] = []
        self.pos_spec: list[tuple] = []
        for name in J.JOINT_NAMES:
            spec = jmap.joints[name]
            if spec is None:
                self.pos_spec.append(("none",))
                self.rot_src.append(self.rot_src[J.PARENTS[J.JOINT_INDEX[name]]])
            elif isinstance(spec, dict):
                a, b = (self._find(n, jmap) for n in spec["between"])
                self.pos_spec.append(("between", a, b, float(spec.get("t", 0.5))))
                self.rot_src.append(a)
            elif spec.endswith("/end"):
                s = self._find(spec[:-4], jmap)
                if s not in src.end_sites or np.linalg.norm(src.end_sites[s]) < 1e-6:
                    self.pos_spec.append(("none",))
                else:
                    self.pos_spec.append(("end", s))
                self.rot_src.append(s)
            else:
                s = self._find(spec, jmap)
                self.pos_spec.append(("joint", s))
                self.rot_src.append(s)

    def _find(self, name: str, jmap: JointMap) -> int:
        for alt in name.split("|"):  # "root|hip": the first name the source has
            if alt in self.index:
                return self.index[alt]
        raise KeyError(f"joint map {jmap.name!r} names {name!r}, which {self.src.path} lacks")

    def positions(self, glob: Tensor, pos: Tensor) -> Tensor:
        """(T, 24, 3) SMPL joint positions; NaN where the map gives no source point."""
        out: list[Tensor] = []
        for spec in self.pos_spec:
            kind = spec[0]
            if kind == "joint":
                out.append(pos[:, spec[1]])
            elif kind == "end":
                end = torch.as_tensor(self.src.end_sites[spec[1]], dtype=pos.dtype)
                out.append(pos[:, spec[1]] + glob[:, spec[1]] @ end)
            elif kind == "between":
                out.append(torch.lerp(pos[:, spec[1]], pos[:, spec[2]], spec[3]))
            else:
                out.append(torch.full_like(pos[:, 0], float("nan")))
        return torch.stack(out, dim=1)

    def unmapped(self) -> list[int]:
        return [j for j, spec in enumerate(self.pos_spec) if spec[0] == "none"]


def retarget(src: SourceMotion, jmap: JointMap | None = None) -> tuple[Retargeted, dict]:
    """Retarget ``src``; returns the clip (at the source rate) and fidelity statistics."""
    jmap = jmap or JointMap.for_source(src)
    res = _Resolver(src, jmap)
    rot = torch.as_tensor(src.local_rot, dtype=torch.float64)
    trans = torch.as_tensor(src.local_trans, dtype=torch.float64)
    glob_s, pos_s = _source_fk(rot, trans, src.parents)

    canon, none, rs = canonical_tpose(), res.unmapped(), torch.tensor(res.rot_src)
    zero = _source_fk(torch.eye(3, dtype=torch.float64).expand(1, len(src.parents), 3, 3),
                      torch.as_tensor(src.offsets, dtype=torch.float64)[None], src.parents)
    fixed = isinstance(jmap.rest, dict) and "rotations" in jmap.rest  # fixed for the rig
    if jmap.rest == "auto":   # a rig no map knows may be Z-up: the canonical rules need Y up
        glob_s, pos_s, zero = _upright_world(res, glob_s, pos_s, zero)
        ref_glob, ref_pos = _auto_reference(res, glob_s, pos_s, zero)
    elif fixed or jmap.rest == "zero":
        ref_glob, ref_pos = zero
    else:  # one frame of the clip
        ref_glob, ref_pos = _frame(glob_s, pos_s, jmap.rest["frame"])
    ref_smpl = res.positions(ref_glob, ref_pos)[0]
    fallback: list[str] = []
    if fixed:
        a = R.quat_to_matrix(torch.tensor(jmap.rest["rotations"], dtype=torch.float64))
    else:
        a, fallback = canonical_frames(glob_s[:, rs], res.positions(glob_s, pos_s), canon)
    leg = lambda p: (p[4] - p[1]).norm() + (p[7] - p[4]).norm()
    scale = float(leg(ref_smpl) / leg(canon))  # subject / canonical size, for unmapped leaves
    # the subject's rest skeleton: its reference-pose bones, carried into the T-pose by A
    to_tpose = a @ ref_glob[0, rs].transpose(-1, -2)
    rest = torch.zeros(24, 3, dtype=torch.float64)
    for j in range(1, 24):
        p = J.PARENTS[j]
        bone = (canon[j] - canon[p]) * scale if j in none else to_tpose[p] @ (ref_smpl[j] - ref_smpl[p])
        rest[j] = rest[p] + bone

    # every frame
    pos_t = res.positions(glob_s, pos_s)
    glob = glob_s[:, rs] @ a.transpose(-1, -2)
    for j in range(24):
        kids = [c for c in J.children(j) if c not in none]
        if len(kids) == 1:
            pred = glob[:, j] @ (rest[kids[0]] - rest[j])
            glob[:, j] = R.rotation_between(pred, pos_t[:, kids[0]] - pos_t[:, j]) @ glob[:, j]
        elif kids and j != 0:  # children may ride on other source bones: best fit per frame
            # (never the pelvis: the root sensor must follow its own bone, ReActIdle's hips
            # ride on pelvis.L/R bones that turn on their own)
            glob[:, j] = _kabsch((rest[kids] - rest[j]).expand(len(glob), -1, -1),
                                 pos_t[:, kids] - pos_t[:, j, None])
    for j in none:  # leaves with no source point ride on their parent
        p = J.PARENTS[j]
        pos_t[:, j] = pos_t[:, p] + glob[:, p] @ (rest[j] - rest[p])
    local = K.global_to_local(glob)
    out = Retargeted(src.name, local.float(), pos_t[:, 0].float(), rest.float(), src.fps,
                     dict(src.meta, joint_map=jmap.name, canonical_fallback=fallback))
    return out, fidelity(out, pos_t)


def _upright_world(res: _Resolver, glob: Tensor, pos: Tensor, zero) -> tuple:
    """The motion turned so that the body's up (pelvis -> head over the clip, snapped to the
    nearest axis) is +Y; SMPL points are linear in the source's, so they turn too."""
    p = res.positions(glob, pos)
    up = (p[:, 15] - p[:, 0]).nanmean(0)
    axes = torch.cat((torch.eye(3), -torch.eye(3))).double()
    w = R.rotation_between(axes[int((axes @ up.nan_to_num(0.0)).argmax())], _UP)
    return w @ glob, pos @ w.T, (w @ zero[0], zero[1] @ w.T)


def _auto_reference(res: _Resolver, glob: Tensor, pos: Tensor, zero) -> tuple[Tensor, Tensor]:
    """rest "auto": the pose the subject's rest skeleton is read from: the zero pose if it
    stands upright (legs down, spine up), else the clip's most upright frame (rigs whose
    zero pose is no pose, e.g. bones along local X)."""
    unit = lambda v: v / v.norm(dim=-1, keepdim=True).clamp_min(1e-9)

    def upright(p: Tensor) -> Tensor:   # (T, 24, 3) -> (T,) the worst of legs and spine
        legs = unit(p[:, [7, 8]] - p[:, [1, 2]]) @ -_UP
        return torch.minimum(legs.amin(-1), unit(p[:, 12] - p[:, 0]) @ _UP)
    if float(upright(res.positions(*zero))[0]) > 0.9:
        return zero
    return _frame(glob, pos, int(upright(res.positions(glob, pos)).argmax()))


def _frame(glob: Tensor, pos: Tensor, k: int) -> tuple[Tensor, Tensor]:
    if not 0 <= int(k) < glob.shape[0]:
        raise ValueError(f"reference frame {k} is outside the clip's {glob.shape[0]} frames")
    return glob[int(k):int(k) + 1], pos[int(k):int(k) + 1]


def rig_rest_rotations(src: SourceMotion, jmap: JointMap) -> list[list[float]]:
    """The canonical T-pose frames A_j one clip gives a rig (``motion.canonical``), as
    quaternions for a joint map's ``"rest": {"rotations": ...}``: for an odd rig whose clips
    should all share the constants of one well-moving clip."""
    res = _Resolver(src, jmap)
    glob, pos = _source_fk(torch.as_tensor(src.local_rot, dtype=torch.float64),
                           torch.as_tensor(src.local_trans, dtype=torch.float64), src.parents)
    a, _ = canonical_frames(glob[:, torch.tensor(res.rot_src)], res.positions(glob, pos),
                            canonical_tpose())
    return [[round(float(x), 7) for x in q] for q in R.matrix_to_quat(a)]


def _source_fk(rot: Tensor, trans: Tensor, parents) -> tuple[Tensor, Tensor]:
    """FK over the source tree with per-frame translations (BVH position channels)."""
    glob = K.local_to_global(rot, parents)
    pos = [trans[:, 0].expand(rot.shape[0], 3)]
    for j in range(1, len(parents)):
        p = parents[j]
        t = trans[:, j] if trans.shape[0] > 1 else trans[0, j].expand(rot.shape[0], 3)
        pos.append(pos[p] + (glob[:, p] @ t[..., None])[..., 0])
    return glob, torch.stack(pos, dim=1)


def fidelity(clip: Retargeted, src_pos: Tensor) -> dict:
    """Joint-position (m) and bone-direction (deg) errors of the retargeted clip, by FK on
    its own rest skeleton, against the source's joint positions."""
    _, pos = K.forward_kinematics(clip.local_rot.double(), clip.rest_joints.double(),
                                  clip.root_pos.double())
    err = (pos - src_pos).norm(dim=-1)
    par = list(J.PARENTS[1:])
    b_out, b_src = pos[:, 1:] - pos[:, par], src_pos[:, 1:] - src_pos[:, par]
    cos = torch.nn.functional.cosine_similarity(b_out, b_src, dim=-1).clamp(-1, 1)
    ang = torch.rad2deg(torch.acos(cos))[:, b_src.norm(dim=-1).amin(0) > 1e-3]  # zero-length bones have no direction
    return {"pos_mean_m": float(err.mean()), "pos_max_m": float(err.max()),
            "dir_mean_deg": float(ang.mean()), "dir_max_deg": float(ang.max())}
