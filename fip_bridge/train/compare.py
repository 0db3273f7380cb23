"""``fip-bridge compare``: the full model, the paper's ablations and the TransPose-style peer
scored on the same evaluation sequences in one run, with each one's per-frame step time.

Every checkpoint is evaluated by ``evaluate.evaluate_model`` on the same sequences (a
dataset split, thinned by ``stride`` so slow peers finish), and timed by
``model.bench.time_steps`` with the eager streaming runner of its architecture, one
performer, one thread, interleaved in rounds so load bursts hit every model alike. The
"average shape" row is the full model fed the table's mean measurements (Table 3).
"""

from __future__ import annotations

import json
import statistics
from pathlib import Path

import torch

from ..model.bench import machine, time_steps
from ..model.stream import load_checkpoint, make_stream
from .evaluate import dataset_sequences, evaluate_model

COLUMNS = ("SIP", "Ang", "Aang", "Pos", "Mesh", "Jitter")


def _label(extra: dict, path: str) -> str:
    t = extra.get("training", {})
    if t.get("arch") == "transpose":
        name = "TransPose-style (online, 5 future frames)"
    else:
        name = {"none": "FIP (full)", "no-shape": "no shape input", "mlp-ik": "MLP IK solver",
                "no-shared-integral": "no shared integral regressor",
                "no-skeleton-supervision": "no skeleton supervision",
                "add-shape": "shape embedding added, not concatenated"}.get(t.get("ablation"),
                                                                          Path(path).stem)
    return f"{name}, {t['epochs_done']:g} ep" if "epochs_done" in t else name


def compare(checkpoints: list[str], data: str, split: str = "test", stride: int = 1,
            average_shape_of: str | None = None, frames: int = 200, rounds: int = 3,
            progress: bool = False) -> dict:
    seqs = [s for i, s in enumerate(dataset_sequences(data, split)) if i % stride == 0]
    models = {}
    for path in checkpoints:
        model, _, extra = load_checkpoint(path)
        models[path] = (model, _label(extra, path), extra.get("training", {}))
    rows = []
    for path, (model, label, training) in models.items():
        r = evaluate_model(model, seqs, progress=progress)
        rows.append({"model": label, "checkpoint": path, "training": training,
                     **{k: r[k] for k in COLUMNS}, "frames": r["frames"]})
        if path == average_shape_of:
            a = evaluate_model(model, seqs, average_shape=True, progress=progress)
            rows.append({"model": "average shape (full model, mean measurements)",
                         "checkpoint": path, "training": training,
                         **{k: a[k] for k in COLUMNS}, "frames": a["frames"]})
    times: dict[str, list[float]] = {p: [] for p in models}
    torch.set_num_threads(1)
    for k in range(rounds):  # interleaved: a burst of load hits every model alike
        for path, (model, _, _) in models.items():
            wall, _ = time_steps(make_stream(model), 1, frames // rounds, 10, seed=k)
            times[path] += wall
    for row in rows:
        t = sorted(times[row["checkpoint"]])
        row["step_ms_median"] = round(statistics.median(t), 3)
        row["step_ms_p99"] = round(t[min(len(t) - 1, int(0.99 * len(t)))], 3)
    out = {"split": split, "stride": stride, "sequences": len(seqs), "machine": machine(),
           "rows": rows}
    out["markdown"] = markdown(out)
    return out


def markdown(out: dict) -> str:
    head = "| model | SIP deg | Ang deg | Aang deg | Pos cm | Mesh cm | Jitter km/s³ | step ms (median / p99) |"
    lines = [head, "|" + "---|" * 8]
    for r in out["rows"]:
        vals = " | ".join("-" if r[k] is None else f"{r[k]:.2f}" for k in COLUMNS)
        lines.append(f"| {r['model']} | {vals} | {r['step_ms_median']:.2f} / {r['step_ms_p99']:.2f} |")
    return "\n".join(lines)


def register_args(p) -> None:
    p.add_argument("checkpoints", nargs="+", help="checkpoints trained on the same split")
    p.add_argument("--data", required=True, help="the dataset folder they were trained on")
    p.add_argument("--split", default="test")
    p.add_argument("--stride", type=int, default=1, help="every N-th sequence (slow peers)")
    p.add_argument("--average-shape-of", help="also score this checkpoint with mean measurements")
    p.add_argument("--json", help="write the result here too")


def run(args) -> int:
    out = compare(args.checkpoints, args.data, args.split, args.stride, args.average_shape_of)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    print(f"{out['sequences']} sequences of {args.split} (every {args.stride}), "
          f"{out['rows'][0]['frames']:,} frames; {out['machine']}")
    print(out["markdown"])
    return 0
