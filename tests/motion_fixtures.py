"""Small motion files made in code, for tests that must not depend on ../shared."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch

from fip_bridge.body import joints as J
from fip_bridge.body import rotations as R
from fip_bridge.motion.retarget import canonical_tpose

MOCAP = Path(__file__).resolve().parents[1].parent / "shared" / "mocap"


def smpl_motion(frames: int = 90, fps: float = 60.0, seed: int = 0) -> torch.Tensor:
    """(T, 24, 3, 3) smooth local rotations: a walk-like swing of hips, knees and elbows."""
    g = torch.Generator().manual_seed(seed)
    t = torch.arange(frames, dtype=torch.float64)[:, None] / fps
    phase = torch.rand(24, 3, generator=g, dtype=torch.float64) * 2 * math.pi
    amp = torch.rand(24, 3, generator=g, dtype=torch.float64) * 0.4
    aa = amp * torch.sin(2 * math.pi * 1.2 * t[..., None] + phase)
    aa[:, list(J.IGNORED_JOINTS)] = 0.0
    return R.axis_angle_to_matrix(aa)


def anatomical_motion(frames: int = 240, fps: float = 60.0) -> torch.Tensor:
    """(T, 24, 3, 3) a body standing upright whose knees and elbows bend about their hinges
    (knee: shank back about +X; elbow: forearm forward about -+Y) and whose hips swing
    forward and back: the motion whose canonical frames (``motion.canonical``) are SMPL's
    own, so it retargets to exactly these rotations."""
    t = torch.arange(frames, dtype=torch.float64) / fps
    aa = torch.zeros(frames, 24, 3, dtype=torch.float64)
    bend = 0.6 * (1 - torch.cos(2 * math.pi * 0.9 * t))          # 0 .. 69 deg
    for side, sign in (("L", 1.0), ("R", -1.0)):
        aa[:, J.JOINT_INDEX[f"{side}_knee"], 0] = bend
        aa[:, J.JOINT_INDEX[f"{side}_hip"], 0] = -0.4 * torch.sin(2 * math.pi * 0.9 * t)
        aa[:, J.JOINT_INDEX[f"{side}_elbow"], 1] = -sign * bend
    return R.axis_angle_to_matrix(aa)


def write_smpl_bvh(path: Path, local: torch.Tensor, fps: float, root_speed: float = 1.0,
                   twist: torch.Tensor | None = None, world: torch.Tensor | None = None,
                   extra_spine: bool = False) -> None:
    """A BVH of the SMPL tree in centimetres with ZXY channels.

    ``twist`` (24, 3, 3) gives every joint's frame a constant rotation, so the file's zero
    pose is not a T-pose (as in Bandai's rig); frame 0 is then the T-pose. ``world`` turns
    the whole motion (e.g. into a Z-up world); ``extra_spine`` inserts a joint halfway
    between spine1 and spine2 that never turns on its own (a rig with one more spine bone).
    """
    canon = canonical_tpose()
    q = torch.eye(3, dtype=torch.float64).repeat(24, 1, 1) if twist is None else twist
    glob = _local_to_global(local)
    if world is not None:
        glob = world @ glob
    src_glob = glob @ q  # source joint frame = SMPL frame turned by q
    src_local = torch.cat((src_glob[:, :1], q[None, [max(p, 0) for p in J.PARENTS[1:]]].transpose(-1, -2)
                           @ glob[:, [max(p, 0) for p in J.PARENTS[1:]]].transpose(-1, -2)
                           @ src_glob[:, 1:]), dim=1)
    lines, order = ["HIERARCHY"], []

    def emit(j: int, depth: int) -> None:
        order.append(j)  # MOTION values follow the hierarchy's depth-first order
        pad = "  " * depth
        p = J.PARENTS[j]
        off = canon[j] - canon[p] if p >= 0 else torch.zeros(3, dtype=torch.float64)
        if p >= 0:
            off = q[p].T @ off  # the bone as the parent's (turned) frame sees it
        if extra_spine and j == 6:   # spine1b: half of spine1's bone, no turn of its own
            order[-1:] = [-1, j]    # its channels come first
            lines.append(f"{pad}JOINT spine1b")
            lines.append(pad + "{")
            lines.append(f"{pad}  OFFSET " + " ".join(f"{50 * x:.6f}" for x in off.tolist()))
            lines.append(f"{pad}  CHANNELS 3 Zrotation Xrotation Yrotation")
            off, pad, depth = off / 2, pad + "  ", depth + 1
        lines.append(f"{pad}{'ROOT' if p < 0 else 'JOINT'} {J.JOINT_NAMES[j]}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET " + " ".join(f"{100 * x:.6f}" for x in off.tolist()))
        ch = "6 Xposition Yposition Zposition" if p < 0 else "3"
        lines.append(f"{pad}  CHANNELS {ch} Zrotation Xrotation Yrotation")
        kids = J.children(j)
        for c in kids:
            emit(c, depth + 1)
        if not kids:
            lines.extend([f"{pad}  End Site", pad + "  {", f"{pad}    OFFSET 0 0 0", pad + "  }"])
        lines.append(pad + "}")
        if extra_spine and j == 6:
            lines.append(pad[:-2] + "}")

    emit(0, 0)
    n = local.shape[0]
    lines += ["MOTION", f"Frames: {n}", f"Frame Time: {1.0 / fps:.8f}"]
    root = torch.zeros(n, 3, dtype=torch.float64)
    root[:, 1] = 0.95
    root[:, 2] = torch.arange(n, dtype=torch.float64) / fps * root_speed
    if world is not None:
        root = root @ world.T
    eye = torch.eye(3, dtype=torch.float64).expand(n, 1, 3, 3)
    src_local = torch.cat((src_local, eye), dim=1)   # index -1: the extra joint's rotation
    zxy = _matrix_to_zxy(src_local[:, order])
    for f in range(n):
        vals = [100 * x for x in root[f].tolist()] + zxy[f].reshape(-1).tolist()
        lines.append(" ".join(f"{v:.6f}" for v in vals))
    path.write_text("\n".join(lines) + "\n")


def smpl_joint_map(path: Path, rest="zero") -> Path:
    spec = {"name": "smpl-names", "rest": rest, "joints": {n: n for n in J.JOINT_NAMES}}
    path.write_text(json.dumps(spec))
    return path


def _local_to_global(local):
    from fip_bridge.body.kinematics import local_to_global
    return local_to_global(local)


def _matrix_to_zxy(m: torch.Tensor) -> np.ndarray:
    """Euler ZXY (degrees) with R = Rz Rx Ry, the inverse of ``euler_to_matrix(.., "ZXY")``."""
    m = m.numpy()
    x = np.arcsin(np.clip(m[..., 2, 1], -1, 1))
    z = np.arctan2(-m[..., 0, 1], m[..., 1, 1])
    y = np.arctan2(-m[..., 2, 0], m[..., 2, 2])
    return np.degrees(np.stack((z, x, y), axis=-1))


def source_fk(m, t=0):
    """Joint positions of frame t, per-frame translations included (SourceMotion's rule)."""
    R, tr = m.local_rot[t].astype(float), m.local_trans[t].astype(float)
    G, p = [None] * len(m.parents), [None] * len(m.parents)
    for j, par in enumerate(m.parents):
        G[j], p[j] = (R[j], tr[j]) if par < 0 else (G[par] @ R[j], p[par] + G[par] @ tr[j])
    return np.array(p), G


def _axis_rotation(axis: int, deg: float) -> np.ndarray:
    """Rotation by ``deg`` degrees about x, y or z (0, 1, 2), written out here rather than
    taken from ``body.rotations``: the importers' expected values stay independent of it."""
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    i, k = [(1, 2), (2, 0), (0, 1)][axis]
    m = np.eye(3)
    m[i, i], m[i, k], m[k, i], m[k, k] = c, -s, s, c
    return m


def rx(deg):
    return _axis_rotation(0, deg)


def ry(deg):
    return _axis_rotation(1, deg)


def rz(deg):
    return _axis_rotation(2, deg)
