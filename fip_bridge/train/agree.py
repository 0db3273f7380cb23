"""``fip-bridge motion agree``: two exports of one captured take, scored against each other.

Labels belong to the body, not the rig: the same motion read from two files (CMU's ASF/AMC
and its BVH conversion, or a user's rig against a reference export) must retarget to the
same SMPL-24 rotations. Both files are retargeted as the dataset builder does (glitch frames
trimmed), kept at their own rate when they share it (a 60 Hz subsample could leave them half
a frame apart) or else resampled to 60 Hz, aligned in time (the lag that best matches the
knees' and elbows' bend and the pelvis's height, all rig- and heading-free), and then A is
scored as if it were a prediction of B with the evaluation's own metrics
(``metrics.frame_errors``: SIP, Ang, Pos on B's rest skeleton), plus each joint's median
local and root-frame global disagreement.
"""

from __future__ import annotations

from pathlib import Path

import torch

from ..body import joints as J
from ..body import kinematics as K
from ..motion.files import load_motions
from ..motion.resample import resample, trim_glitches
from ..motion.retarget import JointMap, Retargeted, retarget
from .metrics import Accumulator, angle_deg, frame_errors, root_fk

MAX_LAG_S = 1.0   # exports of one take start within a second of each other


def load_clip(path: str, joint_map: str | None = None) -> Retargeted:
    """One file as an SMPL-24 clip at the file's own rate, glitch frames trimmed; an
    ``.amc`` brings the ``.asf`` of its folder."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{path}: no such motion file")
    paths = [p]
    if p.suffix.lower() == ".amc":
        paths = sorted(p.parent.glob("*.asf")) + [p]
    errors: list[str] = []
    src = next(iter(load_motions([str(x) for x in paths],
                                 on_error=lambda f, e: errors.append(str(e)))), None)
    if src is None:
        raise ValueError(f"{path}: no motion could be read" + (f" ({errors[0]})" if errors else ""))
    jmap = JointMap.load(joint_map) if joint_map else None
    return trim_glitches(retarget(src, jmap)[0])


def _signal(clip: Retargeted) -> torch.Tensor:
    """(T, 5) the knees' and elbows' bend angles and the pelvis's height, each standardised:
    what two exports of a take share whatever their rig, world heading and bone lengths."""
    _, pos = K.forward_kinematics(clip.local_rot.double(), clip.rest_joints.double(),
                                  clip.root_pos.double())
    unit = lambda v: v / v.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    cols = []
    for top, mid, low in ((1, 4, 7), (2, 5, 8), (16, 18, 20), (17, 19, 21)):
        cols.append((unit(pos[:, mid] - pos[:, top]) * unit(pos[:, low] - pos[:, mid])).sum(-1))
    sig = torch.stack(cols + [pos[:, 0, 1]], dim=-1)
    return (sig - sig.mean(0)) / sig.std(0).clamp_min(1e-6)


def best_lag(a: Retargeted, b: Retargeted, max_lag: int) -> int:
    """Frames to drop from the start of A (positive) or of B (negative) to align them."""
    sa, sb = _signal(a), _signal(b)
    best, lag = float("inf"), 0
    for k in range(-max_lag, max_lag + 1):
        x, y = (sa[k:], sb) if k >= 0 else (sa, sb[-k:])
        n = min(len(x), len(y))
        if n < 30:
            continue
        cost = float(((x[:n] - y[:n]) ** 2).mean())
        if cost < best:
            best, lag = cost, k
    return lag


def agree_clips(a: Retargeted, b: Retargeted) -> dict:
    """A scored as a prediction of B: frame-weighted SIP, Ang, Pos and per-joint tables."""
    k = best_lag(a, b, int(MAX_LAG_S * a.fps))
    la, lb = a.local_rot.double(), b.local_rot.double()
    la, lb = (la[k:], lb) if k >= 0 else (la, lb[-k:])
    n = min(len(la), len(lb))
    la, lb = la[:n], lb[:n]
    rest = b.rest_joints.double()
    glob_a, _ = root_fk(la, rest)
    glob_b, _ = root_fk(lb, rest)
    err = frame_errors(la, glob_a[:, list(J.REGRESSED_JOINTS)], lb, rest, b.fps)
    acc = Accumulator()
    acc.add(err)
    s = acc.summary()
    local = angle_deg(la[:, 1:], lb[:, 1:]).median(0).values
    glob = angle_deg(glob_a, glob_b).median(0).values
    joints = {J.JOINT_NAMES[j]: {"local_median_deg": round(float(local[j - 1]), 2),
                                 "global_median_deg": round(float(glob[j]), 2)}
              for j in range(1, J.NUM_JOINTS)}
    return {"frames": n, "fps": b.fps, "lag_frames": k, "SIP": s["SIP"], "Ang": s["Ang"],
            "Pos": s["Pos"], "joints": joints}


def agree(path_a: str, path_b: str, joint_map_a: str | None = None,
          joint_map_b: str | None = None) -> dict:
    a, b = load_clip(path_a, joint_map_a), load_clip(path_b, joint_map_b)
    if abs(a.fps - b.fps) > 1e-3:   # different rates meet at the model's
        a, b = resample(a), resample(b)
    out = agree_clips(a, b)
    out.update(a=str(path_a), b=str(path_b), joint_map_a=a.meta.get("joint_map"),
               joint_map_b=b.meta.get("joint_map"))
    lines = [f"A {path_a} (joint map {out['joint_map_a']})",
             f"B {path_b} (joint map {out['joint_map_b']})",
             f"{out['frames']} frames at {out['fps']:g} Hz aligned (A's frame "
             f"{max(out['lag_frames'], 0)} is B's frame {max(-out['lag_frames'], 0)})",
             f"SIP {out['SIP']:.2f} deg  Ang {out['Ang']:.2f} deg  Pos {out['Pos']:.2f} cm",
             "joint        local (median deg)  root-frame global (median deg)"]
    for name, r in out["joints"].items():
        lines.append(f"  {name:11s} {r['local_median_deg']:8.1f} {r['global_median_deg']:14.1f}")
    out["text"] = "\n".join(lines)
    return out


def weighted(results: list[dict]) -> dict:
    """Frame-weighted SIP, Ang and Pos over several takes."""
    n = sum(r["frames"] for r in results)
    return {m: sum(r[m] * r["frames"] for r in results) / n for m in ("SIP", "Ang", "Pos")} | {
        "frames": n}
