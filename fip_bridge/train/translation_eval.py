"""Drift, foot skating and height of the root translation on held-out clips, per motion kind.

``evaluate_translation`` runs a translator of ``fip_bridge.motion.translation``
(``method``: ``gait`` or ``contact``) over the sequences of a dataset split, fed by
root-relative joint positions in the root frame (ground truth by default; pass ``predict``
to evaluate a model's poses) and the sequence's own (corrupted) sensors, and compares the
root's path with the ground truth, next to a zero-velocity baseline (the root never moves).

- drift per metre walked: horizontal root error at the last frame (``final``) and averaged
  over frames (``mean``), divided by the distance the ground-truth root travelled
  (measured on a 0.5 s grid so sway does not count as walking), pooled over sequences that
  travel at least ``min_distance`` metres (sum of errors / sum of distances);
- standing drift: the final error of sequences that travel less than 0.5 m, in cm and in
  cm per minute (pooled: sum of errors / sum of minutes);
- foot skating: mean horizontal speed (cm/s) of a foot in frames where the ground-truth
  foot is planted (ankle speed below ``CONTACT_SPEED``), in the reconstructed world
  (``gt_skate`` is the ground truth's own under that label: the floor of the measure);
- vertical: mean |error| of the root's height change since the first frame (cm), and per
  sequence the error of its highest rise (``peak``: a jump's height);
- ``kinds``: all of it per motion kind (``motion_kind``: from the corpus and clip name),
  and ``walk_pace`` / ``run_pace`` by average speed.

``python -m fip_bridge.train.translation_eval DATASET [SPLIT] [MAX|all] [CHECKPOINT|default]
[--acc-smoothing N] [--method gait,contact] [--cache DIR] [--plot FILE.png]`` prints the
per-kind table and JSON; no checkpoint: ground-truth poses. ``--acc-smoothing 1`` keeps
only the sequences synthesised with the realistic (unsmoothed) accelerometer.
"""

from __future__ import annotations

import re
from typing import Callable

import numpy as np
import torch

from ..body import rotations as R
from ..body.joints import POSITION_JOINTS
from ..motion.translation import TRANSLATORS
from .shards import FPS, iter_sequences

CONTACT_SPEED = 0.2  # m/s: a ground-truth ankle slower than this is planted
_GRID = 30           # frames between samples of the path length (0.5 s at 60 Hz)
_ANKLES = (7, 8)
RUN_SPEED = 1.8  # m/s: sequences faster on average count as running in the breakdown
_SHANK_SENSORS = (2, 3)  # left_shank, right_shank in SENSOR_SITES order
_PELVIS_SENSOR = 5
KINDS = ("walk", "run", "jump", "turn", "stand", "sit", "dance", "other")
# clip-name words -> kind, first match wins (HDM05 classes, Bandai contents)
_WORDS = (("jump", "jump"), ("hop", "jump"), ("walk-turn", "turn"), ("turn", "turn"),
          ("run", "run"), ("dash", "run"), ("jog", "run"), ("walk", "walk"), ("sneak", "walk"),
          ("sit", "sit"), ("lie", "sit"), ("squat", "sit"), ("deposit", "sit"),
          ("raise-up", "stand"), ("wave", "stand"), ("bye", "stand"), ("bow", "stand"),
          ("guide", "stand"), ("idle", "stand"))


def motion_kind(corpus: str, clip: str) -> str:
    """The clip's motion kind from its corpus and name: ReActIdle is standing, CMU's dance
    corpus (salsa) is dance, CMU subject 03 walks on uneven ground; other names by word."""
    corpus, clip = str(corpus).lower(), str(clip).lower()
    if corpus.startswith("reactidle"):
        return "stand"
    if corpus == "cmu-dance" or "salsa" in clip:
        return "dance"
    if corpus.startswith("cmu") and re.match(r"0?3(_|~|$)", clip):
        return "walk"
    for word, kind in _WORDS:
        if word in clip:
            return kind
    return "other"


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


def translate(seq: dict, joints: np.ndarray, root_rot: np.ndarray, method: str = "gait",
              use_acc: bool = True, **translator_args) -> tuple[np.ndarray, np.ndarray]:
    """Run one translator over a sequence, fed as the server feeds it: the root path
    (F, 3) and the ankles' world positions (F, 2, 3)."""
    tr = TRANSLATORS[method](seq["rest_joints"], fps=FPS, **translator_args)
    n = len(joints)
    root, feet = np.zeros((n, 3)), np.zeros((n, 2, 3))
    acc = seq["imu_acc"].astype(np.float64) if use_acc else None
    ori = seq["imu_ori"].astype(np.float64)
    for t in range(n):
        root[t] = tr.step(joints[t], root_rot[t], None if acc is None else acc[t, list(_SHANK_SENSORS)],
                          shank_quat=ori[t, list(_SHANK_SENSORS)],
                          pelvis_acc=None if acc is None else acc[t, _PELVIS_SENSOR])
        feet[t] = tr.feet
    return root, feet


def run_sequence(seq: dict, joints: np.ndarray, root_rot: np.ndarray, use_acc: bool = True,
                 method: str = "gait", keep_path: bool = False, **translator_args) -> dict:
    """Translate one sequence (``joints`` (F, 19 | 24, 3) root-relative in the root frame,
    ``root_rot`` (F, 3, 3)) and score it against its ground truth: per-sequence sums."""
    if len(joints) != len(seq["joint_pos"]) or len(root_rot) != len(joints):
        raise ValueError(f"{seq.get('seq_clip')}: {len(joints)} predicted frames, "
                         f"{len(root_rot)} rotations for {len(seq['joint_pos'])} frames")
    n = len(joints)
    root, feet = translate(seq, joints, root_rot, method, use_acc, **translator_args)
    gt = seq["joint_pos"].astype(np.float64)
    gt_root = gt[:, 0, [0, 2]] - gt[0, 0, [0, 2]]
    gt_feet = gt[:, list(_ANKLES)]
    planted = np.linalg.norm(np.diff(gt_feet, axis=0), axis=-1) * FPS < CONTACT_SPEED
    planted = np.concatenate((planted[:1], planted))
    pred_root = root[:, [0, 2]] - root[0, [0, 2]]
    err = np.linalg.norm(pred_root - gt_root, axis=1)
    zero_err = np.linalg.norm(gt_root, axis=1)
    rise, gt_rise = root[:, 1] - root[0, 1], gt[:, 0, 1] - gt[0, 0, 1]
    # the zero-velocity baseline's feet: the root-relative feet around a fixed root
    rel_feet = np.einsum("fij,fkj->fki", root_rot, joints[:, _joint_rows(joints)])
    out = {"distance": _path_length(gt_root), "seconds": n / FPS, "frames": n,
           "final": err[-1], "mean": err.mean(),
           "zero_final": zero_err[-1], "zero_mean": zero_err.mean(),
           "vertical": float(np.abs(rise - gt_rise).sum()),
           "peak": abs(float(rise.max() - gt_rise.max())),
           "kind": motion_kind(seq.get("seq_corpus", ""), seq.get("seq_clip", "")),
           "clip": str(seq.get("seq_clip", ""))}
    out["skate"], out["planted"] = _skating(feet[:, :, [0, 2]], planted)
    out["zero_skate"], _ = _skating(rel_feet[:, :, [0, 2]], planted)
    out["gt_skate"], _ = _skating(gt_feet[:, :, [0, 2]], planted)
    if keep_path:  # for --plot
        out["path"] = (np.c_[pred_root, rise], np.c_[gt_root, gt_rise])
    return out


def _joint_rows(joints: np.ndarray) -> list[int]:
    return list(_ANKLES) if joints.shape[1] == 24 else [POSITION_JOINTS.index(j) for j in _ANKLES]


def evaluate_methods(dataset_dir, split: str = "test", max_sequences: int | None = None,
                     predict: Callable[[dict], object] | None = None,
                     methods: tuple[str, ...] = ("gait",), acc_smoothing: int | None = None,
                     use_acc: bool = True, keep_paths: bool = False,
                     **translator_args) -> dict[str, list[dict]]:
    """Per-sequence rows of every method over one pass of the split (the poses are
    predicted once). ``acc_smoothing``: only sequences synthesised with that stencil."""
    rows = {m: [] for m in methods}
    taken = 0
    for seq in iter_sequences(dataset_dir, split):
        if acc_smoothing is not None and int(seq.get("seq_acc_n", acc_smoothing)) != acc_smoothing:
            continue
        if max_sequences is not None and taken >= max_sequences:
            break
        taken += 1
        gt_joints, gt_rot = ground_truth_inputs(seq)
        if predict is None:
            joints, rot = gt_joints, gt_rot
        else:
            p = predict(seq)
            joints, rot = p if isinstance(p, tuple) else (p, gt_rot)
            joints, rot = np.asarray(joints, np.float64), np.asarray(rot, np.float64)
        for m in methods:
            rows[m].append(run_sequence(seq, joints, rot, use_acc=use_acc, method=m,
                                        keep_path=keep_paths, **translator_args))
    return rows


def evaluate_translation(dataset_dir, split: str = "test", max_sequences: int | None = None,
                         predict: Callable[[dict], object] | None = None,
                         min_distance: float = 1.0, use_acc: bool = True, method: str = "gait",
                         acc_smoothing: int | None = None, **translator_args) -> dict:
    """Drift and skating of one translator and of the zero-velocity baseline.

    ``predict(seq)`` returns root-relative root-frame joint positions (F, 19 | 24, 3), or a
    pair (those, root rotations (F, 3, 3)); default: the ground truth of ``seq``.
    """
    rows = evaluate_methods(dataset_dir, split, max_sequences, predict, (method,), acc_smoothing,
                            use_acc, **translator_args)[method]
    return summarize(rows, min_distance) | {"split": split, "method": method}


def model_predictor(checkpoint: str = "default", cache_dir=None) -> Callable[[dict], tuple]:
    """``predict`` for ``evaluate_translation`` from a trained model: its joint positions
    (sequence forward, equal to the streaming API) and the pelvis sensor's orientation, as
    the server feeds the translator. Initial pose: the sequence's first frame.
    ``cache_dir``: keep each sequence's prediction there, keyed by the checkpoint's bytes,
    so a second run (another method, another setting) skips the model."""
    import hashlib
    from pathlib import Path
    from ..body.joints import REGRESSED_JOINTS
    from ..model import load_checkpoint, resolve_checkpoint
    path = resolve_checkpoint(checkpoint)
    model, _, _ = load_checkpoint(path)
    tag = hashlib.md5(Path(path).read_bytes()).hexdigest()

    @torch.no_grad()
    def predict(seq: dict) -> tuple:
        key = hashlib.md5(seq["imu_norm"].tobytes()).hexdigest()[:16]
        cached = None if cache_dir is None else Path(cache_dir) / tag / f"{key}.npy"
        if cached is not None and cached.is_file():
            joints = np.load(cached)
        else:
            g = R.quat_to_matrix(torch.from_numpy(seq["global_rot"][0]).float())
            init = (g[0].T @ g[list(REGRESSED_JOINTS)])[None]
            out = model(torch.from_numpy(seq["imu_norm"]).float()[None],
                        torch.from_numpy(seq["measurements"]).float()[None], init)
            joints = out["joint_positions"][0].double().numpy()
            if cached is not None:
                cached.parent.mkdir(parents=True, exist_ok=True)
                np.save(cached, joints)
        root = R.quat_to_matrix(torch.from_numpy(seq["imu_ori"][:, -1]).double()).numpy()
        return joints, root
    predict.checkpoint_md5 = tag
    return predict


def summarize(rows: list[dict], min_distance: float = 1.0) -> dict:
    """Pool per-sequence numbers; ``walk_pace`` / ``run_pace`` split the moving sequences
    by their average ground-truth speed (under / over ``RUN_SPEED``), ``kinds`` by kind."""
    moving = [r for r in rows if r["distance"] >= min_distance]
    still = [r for r in rows if r["distance"] < 0.5]
    cm = lambda k: 100 * float(np.mean([r[k] for r in still])) if still else float("nan")
    out = {"sequences": len(rows), "walking_sequences": len(moving),
           "standing_sequences": len(still), **_pooled(moving, rows),
           "standing_drift_final_cm": cm("final"), "zero_standing_drift_final_cm": cm("zero_final")}
    for name, fast in (("walk_pace", False), ("run_pace", True)):
        part = [r for r in moving if (r["distance"] / r["seconds"] >= RUN_SPEED) == fast]
        out[name] = {"sequences": len(part)} | _pooled(part, part)
    out["kinds"] = {}
    for kind in KINDS:
        part = [r for r in rows if r["kind"] == kind]
        if part:
            mv = [r for r in part if r["distance"] >= min_distance]
            out["kinds"][kind] = {"sequences": len(part), "moving": len(mv),
                                  "minutes": round(sum(r["seconds"] for r in part) / 60, 2)
                                  } | _pooled(mv, part)
    return out


def _pooled(moving: list[dict], rows: list[dict]) -> dict:
    """Drift per metre over ``moving`` (sum of errors / sum of distances), skating, height
    and standing drift per minute over ``rows``."""
    dist = sum(r["distance"] for r in moving)
    planted = sum(r["planted"] for r in rows)
    frames = sum(r.get("frames", 0) for r in rows)
    still = [r for r in rows if r["distance"] < 0.5]
    minutes = sum(r["seconds"] for r in still) / 60
    ratio = lambda k: (sum(r[k] for r in moving) / dist) if dist > 0 else float("nan")
    skate = lambda k: 100 * sum(r[k] for r in rows) / planted if planted else float("nan")
    nan = float("nan")
    return {
        "metres_walked": round(dist, 2),
        "drift_final_per_m": ratio("final"), "drift_mean_per_m": ratio("mean"),
        "zero_drift_final_per_m": ratio("zero_final"), "zero_drift_mean_per_m": ratio("zero_mean"),
        "skate_cm_s": skate("skate"), "zero_skate_cm_s": skate("zero_skate"),
        "gt_skate_cm_s": skate("gt_skate"),
        "standing_cm_per_min": 100 * sum(r["final"] for r in still) / minutes if minutes else nan,
        "vertical_cm": 100 * sum(r.get("vertical", 0.0) for r in rows) / frames if frames else nan,
        "peak_cm": 100 * float(np.mean([r["peak"] for r in rows])) if rows and "peak" in rows[0] else nan,
    }


def table(results: dict[str, dict]) -> str:
    """Per kind, per method: the issue's numbers as a markdown table."""
    lines = ["| kind | method | seqs (moving) | min | drift % dist | stand cm/min | skate cm/s "
             "(gt) | vert cm | peak cm |", "|---|---|---|---|---|---|---|---|---|"]
    f = lambda v, d=1: "-" if v != v else f"{v:.{d}f}"
    for kind in KINDS:
        for m, res in results.items():
            k = res["kinds"].get(kind)
            if k is None:
                continue
            lines.append(f"| {kind} | {m} | {k['sequences']} ({k['moving']}) | {k['minutes']:.1f} | "
                         f"{f(100 * k['drift_final_per_m'])} | {f(k['standing_cm_per_min'])} | "
                         f"{f(k['skate_cm_s'])} ({f(k['gt_skate_cm_s'])}) | {f(k['vertical_cm'])} | "
                         f"{f(k['peak_cm'])} |")
    return "\n".join(lines)


def plot_paths(rows: dict[str, list[dict]], path, per_kind: int = 1) -> None:
    """Top-down paths (ground truth beside each method) of the longest moving clip of each
    kind, and the height over time of the jump / sit clips, to one PNG."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    first = next(iter(rows.values()))
    picks = []
    for kind in KINDS:
        idx = [i for i, r in enumerate(first) if r["kind"] == kind]
        idx.sort(key=lambda i: -first[i]["distance"] - (first[i]["kind"] in ("jump", "sit")))
        picks += [(kind, i) for i in idx[:per_kind]]
    fig, axes = plt.subplots(2, max(1, len(picks)), figsize=(3.2 * max(1, len(picks)), 6.4),
                             squeeze=False)
    for c, (kind, i) in enumerate(picks):
        top, side = axes[0, c], axes[1, c]
        gt = first[i]["path"][1]
        top.plot(gt[:, 0], gt[:, 1], "k-", lw=2, label="ground truth")
        side.plot(np.arange(len(gt)) / FPS, 100 * gt[:, 2], "k-", lw=2)
        for m, rs in rows.items():
            est = rs[i]["path"][0]
            top.plot(est[:, 0], est[:, 1], lw=1, label=m)
            side.plot(np.arange(len(est)) / FPS, 100 * est[:, 2], lw=1)
        top.set_title(f"{kind}: {first[i]['clip'][:28]}", fontsize=8)
        top.set_aspect("equal", "datalim")
        top.set_xlabel("x (m)", fontsize=7)
        side.set_xlabel("s", fontsize=7)
        side.set_ylabel("root rise (cm)", fontsize=7)
        if c == 0:
            top.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    import argparse
    import json
    p = argparse.ArgumentParser(prog="python -m fip_bridge.train.translation_eval")
    p.add_argument("dataset")
    p.add_argument("split", nargs="?", default="test")
    p.add_argument("max", nargs="?", default="all")
    p.add_argument("checkpoint", nargs="?", default=None, help="none: ground-truth poses")
    p.add_argument("--acc-smoothing", type=int, default=None)
    p.add_argument("--method", default="gait", help="comma-separated: gait, contact")
    p.add_argument("--cache", default=None, help="folder for the model's predictions")
    p.add_argument("--plot", default=None, help="PNG of a few trajectories")
    a = p.parse_args(argv)
    methods = tuple(a.method.split(","))
    predict = None if a.checkpoint is None else model_predictor(a.checkpoint, a.cache)
    rows = evaluate_methods(a.dataset, a.split, None if a.max == "all" else int(a.max), predict,
                            methods, a.acc_smoothing, keep_paths=a.plot is not None)
    results = {m: summarize(r) | {"split": a.split, "method": m} for m, r in rows.items()}
    if a.plot:
        plot_paths(rows, a.plot)

    def rnd(d):
        return {k: rnd(v) if isinstance(v, dict) else round(v, 4) if isinstance(v, float) else v
                for k, v in d.items()}
    print(json.dumps(rnd(results | {"checkpoint_md5": getattr(predict, "checkpoint_md5", None)}),
                     indent=1))
    print(table(results))


if __name__ == "__main__":
    main()
