"""Drift and foot skating of the gait-based root translation on held-out clips.

``evaluate_translation`` runs ``fip_bridge.motion.translation.GaitTranslator`` over the
sequences of a dataset split, fed by root-relative joint positions in the root frame
(ground truth by default; pass ``predict`` to evaluate a model's poses), and compares the
root's horizontal path with the ground truth, next to a zero-velocity baseline (the root
never moves). Both paths start at the origin.

- drift per metre walked: horizontal root error at the last frame (``final``) and averaged
  over frames (``mean``), divided by the distance the ground-truth root travelled
  (measured on a 0.5 s grid so sway does not count as walking), pooled over sequences that
  travel at least ``min_distance`` metres (sum of errors / sum of distances);
- standing drift: the same errors in cm for sequences that travel less than 0.5 m;
- foot skating: mean horizontal speed (cm/s) of a foot in frames where the ground-truth
  foot is planted (ankle speed below ``CONTACT_SPEED``), in the reconstructed world
  (``gt_skate`` is the ground truth's own under that label: the floor of the measure);
- the same split by pace (``walk_pace``, ``run_pace``), since running drifts far more.

``python -m fip_bridge.train.translation_eval DATASET [SPLIT] [MAX_SEQUENCES]`` prints it.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import torch

from ..body import rotations as R
from ..body.joints import POSITION_JOINTS
from ..motion.translation import GaitTranslator
from .shards import FPS, iter_sequences

CONTACT_SPEED = 0.2  # m/s: a ground-truth ankle slower than this is planted
_GRID = 30           # frames between samples of the path length (0.5 s at 60 Hz)
_ANKLES = (7, 8)
RUN_SPEED = 1.8  # m/s: sequences faster on average count as running in the breakdown
_SHANK_SENSORS = (2, 3)  # left_shank, right_shank in SENSOR_SITES order


def ground_truth_inputs(seq: dict) -> tuple[np.ndarray, np.ndarray]:
    """(root-relative joints in the root frame (F, 24, 3), root rotations (F, 3, 3))."""
    rot = R.quat_to_matrix(torch.from_numpy(seq["global_rot"][:, 0]).double()).numpy()
    pos = seq["joint_pos"].astype(np.float64)
    rel = pos - pos[:, :1]
    return np.einsum("fji,fkj->fki", rot, rel), rot  # R^T (p - p_root), row-wise


def _path_length(xz: np.ndarray) -> float:
    pts = np.concatenate((xz[::_GRID], xz[-1:]))
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


def _skating(feet_xz: np.ndarray, planted: np.ndarray) -> tuple[float, int]:
    """Sum of horizontal foot speeds (m/s) over planted frames, and their count."""
    v = np.linalg.norm(np.diff(feet_xz, axis=0), axis=-1) * FPS  # (F-1, 2)
    m = planted[1:] & planted[:-1]
    return float(v[m].sum()), int(m.sum())


def run_sequence(seq: dict, joints: np.ndarray, root_rot: np.ndarray, use_acc: bool = True,
                 **translator_args) -> dict:
    """Translate one sequence (``joints`` (F, 19 | 24, 3) root-relative in the root frame,
    ``root_rot`` (F, 3, 3)) and score it against its ground truth: per-sequence sums."""
    if len(joints) != len(seq["joint_pos"]) or len(root_rot) != len(joints):
        raise ValueError(f"{seq.get('seq_clip')}: {len(joints)} predicted frames, "
                         f"{len(root_rot)} rotations for {len(seq['joint_pos'])} frames")
    tr = GaitTranslator(seq["rest_joints"], fps=FPS, **translator_args)
    n = len(joints)
    root = np.zeros((n, 3))
    feet = np.zeros((n, 2, 3))
    acc = seq["imu_acc"][:, list(_SHANK_SENSORS)] if use_acc else None
    for t in range(n):
        root[t] = tr.step(joints[t], root_rot[t], None if acc is None else acc[t])
        feet[t] = tr.feet
    gt = seq["joint_pos"].astype(np.float64)
    gt_root = gt[:, 0, [0, 2]] - gt[0, 0, [0, 2]]
    gt_feet = gt[:, list(_ANKLES)]
    planted = np.linalg.norm(np.diff(gt_feet, axis=0), axis=-1) * FPS < CONTACT_SPEED
    planted = np.concatenate((planted[:1], planted))
    pred_root = root[:, [0, 2]] - root[0, [0, 2]]
    err = np.linalg.norm(pred_root - gt_root, axis=1)
    zero_err = np.linalg.norm(gt_root, axis=1)
    # the zero-velocity baseline's feet: the root-relative feet around a fixed root
    rel_feet = np.einsum("fij,fkj->fki", root_rot, joints[:, _joint_rows(joints)])
    out = {"distance": _path_length(gt_root), "seconds": n / FPS,
           "final": err[-1], "mean": err.mean(),
           "zero_final": zero_err[-1], "zero_mean": zero_err.mean()}
    out["skate"], out["planted"] = _skating(feet[:, :, [0, 2]], planted)
    out["zero_skate"], _ = _skating(rel_feet[:, :, [0, 2]], planted)
    out["gt_skate"], _ = _skating(gt_feet[:, :, [0, 2]], planted)
    return out


def _joint_rows(joints: np.ndarray) -> list[int]:
    return list(_ANKLES) if joints.shape[1] == 24 else [POSITION_JOINTS.index(j) for j in _ANKLES]


def evaluate_translation(dataset_dir, split: str = "test", max_sequences: int | None = None,
                         predict: Callable[[dict], object] | None = None,
                         min_distance: float = 1.0, use_acc: bool = True,
                         **translator_args) -> dict:
    """Drift and skating of the translator and of the zero-velocity baseline.

    ``predict(seq)`` returns root-relative root-frame joint positions (F, 19 | 24, 3), or a
    pair (those, root rotations (F, 3, 3)); default: the ground truth of ``seq``.
    """
    rows = []
    for i, seq in enumerate(iter_sequences(dataset_dir, split)):
        if max_sequences is not None and i >= max_sequences:
            break
        gt_joints, gt_rot = ground_truth_inputs(seq)
        if predict is None:
            joints, rot = gt_joints, gt_rot
        else:
            p = predict(seq)
            joints, rot = p if isinstance(p, tuple) else (p, gt_rot)
            joints, rot = np.asarray(joints, np.float64), np.asarray(rot, np.float64)
        rows.append(run_sequence(seq, joints, rot, use_acc=use_acc, **translator_args))
    return summarize(rows, min_distance) | {"split": split}


def model_predictor(checkpoint: str = "default") -> Callable[[dict], tuple]:
    """``predict`` for ``evaluate_translation`` from a trained model: its joint positions
    (sequence forward, equal to the streaming API) and the pelvis sensor's orientation, as
    the server feeds the translator. Initial pose: the sequence's first frame."""
    from ..body.joints import REGRESSED_JOINTS
    from ..model import load_checkpoint, resolve_checkpoint
    model, _, _ = load_checkpoint(resolve_checkpoint(checkpoint))

    @torch.no_grad()
    def predict(seq: dict) -> tuple:
        g = R.quat_to_matrix(torch.from_numpy(seq["global_rot"][0]).float())
        init = (g[0].T @ g[list(REGRESSED_JOINTS)])[None]
        out = model(torch.from_numpy(seq["imu_norm"]).float()[None],
                    torch.from_numpy(seq["measurements"]).float()[None], init)
        root = R.quat_to_matrix(torch.from_numpy(seq["imu_ori"][:, -1]).double()).numpy()
        return out["joint_positions"][0].double().numpy(), root
    return predict


def summarize(rows: list[dict], min_distance: float = 1.0) -> dict:
    """Pool per-sequence numbers; ``walk_pace`` / ``run_pace`` split the moving sequences
    by their average ground-truth speed (under / over ``RUN_SPEED``)."""
    moving = [r for r in rows if r["distance"] >= min_distance]
    still = [r for r in rows if r["distance"] < 0.5]
    cm = lambda k: 100 * float(np.mean([r[k] for r in still])) if still else float("nan")
    out = {"sequences": len(rows), "walking_sequences": len(moving),
           "standing_sequences": len(still), **_pooled(moving, rows),
           "standing_drift_final_cm": cm("final"), "zero_standing_drift_final_cm": cm("zero_final")}
    for name, fast in (("walk_pace", False), ("run_pace", True)):
        part = [r for r in moving if (r["distance"] / r["seconds"] >= RUN_SPEED) == fast]
        out[name] = {"sequences": len(part)} | _pooled(part, part)
    return out


def _pooled(moving: list[dict], rows: list[dict]) -> dict:
    """Drift per metre over ``moving`` (sum of errors / sum of distances), skating over ``rows``."""
    dist = sum(r["distance"] for r in moving)
    planted = sum(r["planted"] for r in rows)
    ratio = lambda k: (sum(r[k] for r in moving) / dist) if dist > 0 else float("nan")
    skate = lambda k: 100 * sum(r[k] for r in rows) / planted if planted else float("nan")
    return {
        "metres_walked": round(dist, 2),
        "drift_final_per_m": ratio("final"), "drift_mean_per_m": ratio("mean"),
        "zero_drift_final_per_m": ratio("zero_final"), "zero_drift_mean_per_m": ratio("zero_mean"),
        "skate_cm_s": skate("skate"), "zero_skate_cm_s": skate("zero_skate"),
        "gt_skate_cm_s": skate("gt_skate"),
    }


if __name__ == "__main__":  # python -m fip_bridge.train.translation_eval DATASET [SPLIT] [MAX] [CKPT]
    import json
    import sys

    args = sys.argv[1:]
    if not args:
        sys.exit("usage: python -m fip_bridge.train.translation_eval DATASET [SPLIT] [MAX] "
                 "[CHECKPOINT|default]  (no checkpoint: ground-truth poses)")
    result = evaluate_translation(args[0], args[1] if len(args) > 1 else "test",
                                  int(args[2]) if len(args) > 2 and args[2] != "all" else None,
                                  model_predictor(args[3]) if len(args) > 3 else None)
    def rnd(d):
        return {k: rnd(v) if isinstance(v, dict) else round(v, 4) if isinstance(v, float) else v
                for k, v in d.items()}
    print(json.dumps(rnd(result), indent=1))
