"""Dataset shards: the on-disk layout, atomic writing, reading and ``dataset inspect``.

A dataset folder holds ``manifest.json`` and ``{group}-{n:04d}.npz`` shards (numpy, no
pickle), one subject group per shard so the split (by subject, chosen once every group's
size is known) is a list of shards in the manifest. Each shard holds S sequences (one clip paired with one body) and their F frames
concatenated; ``seq_start``/``seq_len`` index the frames. Rotations are unit quaternions
(w, x, y, z) in the model frame.

Per sequence: ``seq_clip``, ``seq_subject``, ``seq_corpus``, ``seq_licence`` (strings),
``seq_body`` (body-table row, -1 for the subject's own skeleton), ``seq_acc_n`` (the
acceleration stencil its IMUs were synthesised with; absent in older datasets), ``seq_start``,
``seq_len``, ``measurements`` (S, 4: sex, height, arm, leg), ``skeleton`` (S, 19, 3: FIP's
h0), ``rest_joints`` (S, 24, 3).

Per frame: ``imu_ori`` (F, 6, 4) and ``imu_acc`` (F, 6, 3) the raw (corrupted) sensors,
global frame, gravity-free m/s^2; ``imu_norm`` (F, 5, 12) FIP's normalised input;
``local_rot``/``global_rot`` (F, 24, 4); ``joint_pos`` (F, 24, 3) metres, world.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

SEQ_KEYS = ("seq_clip", "seq_subject", "seq_corpus", "seq_licence", "seq_body",
            "seq_acc_n", "measurements", "skeleton", "rest_joints")
OPTIONAL_SEQ_KEYS = ("seq_acc_n",)  # sequences from other writers may lack them
FRAME_KEYS = ("imu_ori", "imu_acc", "imu_norm", "local_rot", "global_rot", "joint_pos")
SPLITS = ("train", "val", "test")
FPS = 60.0


class ShardWriter:
    """Buffers sequences of one subject group and writes shards of about ``shard_frames`` frames.

    Each shard is written to a temporary name and renamed, so an interrupted build never
    leaves a half-written shard that looks complete.
    """

    def __init__(self, out: Path, prefix: str, shard_frames: int):
        self.out, self.prefix, self.shard_frames = Path(out), prefix, shard_frames
        self.frames = 0
        self.files: list[str] = []
        self._seqs: list[dict] = []
        self._frames = 0

    def add(self, seq: dict) -> None:
        self._seqs.append(seq)
        self._frames += len(seq["imu_acc"])
        self.frames += len(seq["imu_acc"])
        if self._frames >= self.shard_frames:
            self.flush()

    def flush(self) -> None:
        if not self._seqs:
            return
        lens = np.array([len(s["imu_acc"]) for s in self._seqs], dtype=np.int64)
        arrays = {
            "seq_start": np.concatenate(([0], np.cumsum(lens)[:-1])).astype(np.int64),
            "seq_len": lens,
        }
        for k in SEQ_KEYS:
            if k in OPTIONAL_SEQ_KEYS and not all(k in s for s in self._seqs):
                continue
            vals = [s[k] for s in self._seqs]
            arrays[k] = np.array(vals) if isinstance(vals[0], str) else np.stack(vals)
        for k in FRAME_KEYS:
            arrays[k] = np.concatenate([s[k] for s in self._seqs]).astype(np.float32)
        name = f"{self.prefix}-{len(self.files):04d}.npz"
        tmp = self.out / (name + ".tmp.npz")
        np.savez(tmp, **arrays)
        os.replace(tmp, self.out / name)
        self.files.append(name)
        self._seqs, self._frames = [], 0


def load_shard(path: str | Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def iter_sequences(folder: str | Path, split: str | None = None):
    """Yield one dict per sequence (per-frame arrays sliced) from a dataset folder."""
    manifest = read_manifest(folder)
    for sp in SPLITS if split is None else (split,):
        for name in manifest["shards"].get(sp, []):
            shard = load_shard(Path(folder) / name)
            for i, (s, n) in enumerate(zip(shard["seq_start"], shard["seq_len"])):
                seq = {k: shard[k][i] for k in SEQ_KEYS if k in shard}
                seq.update({k: shard[k][s:s + n] for k in FRAME_KEYS}, split=sp)
                yield seq


def read_manifest(folder: str | Path) -> dict:
    path = Path(folder) / "manifest.json"
    if not path.is_file():
        raise FileNotFoundError(f"{folder} is not a fip-bridge dataset (no manifest.json)")
    return json.loads(path.read_text())


def inspect_dataset(folder: str | Path) -> dict:
    """Clips, frames, hours, subjects and sanity statistics per split and overall."""
    manifest = read_manifest(folder)
    report: dict = {"folder": str(folder), "splits": {}}
    acc_all, nan_total = [], 0
    for sp in SPLITS:
        clips, subjects, corpora, frames, seqs, accs = set(), set(), {}, 0, 0, []
        for name in manifest["shards"].get(sp, []):
            shard = load_shard(Path(folder) / name)
            for k in FRAME_KEYS:
                nan_total += int((~np.isfinite(shard[k])).sum())
            seqs += len(shard["seq_len"])
            frames += int(shard["seq_len"].sum())
            for c, s, co, n in zip(shard["seq_clip"], shard["seq_subject"], shard["seq_corpus"],
                                   shard["seq_len"]):
                clips.add((str(co), str(c)))
                subjects.add(str(s))
                corpora[str(co)] = corpora.get(str(co), 0) + int(n)
            mag = np.linalg.norm(shard["imu_acc"], axis=-1)
            accs.append(mag[:: max(1, len(mag) // 20000)])  # a subsample is enough for percentiles
        if not seqs:
            continue
        acc = np.concatenate(accs)
        acc_all.append(acc)
        report["splits"][sp] = {
            "clips": len(clips), "sequences": seqs, "frames": frames,
            "hours": round(frames / FPS / 3600, 3), "subjects": sorted(subjects),
            "frames_per_corpus": corpora,
            "acc_magnitude_percentiles": _percentiles(acc),
        }
    total = sum(s["frames"] for s in report["splits"].values())
    report.update(frames=total, hours=round(total / FPS / 3600, 3),
                  clips=sum(s["clips"] for s in report["splits"].values()),
                  subjects=len({x for s in report["splits"].values() for x in s["subjects"]}),
                  nan_count=nan_total,
                  acc_magnitude_percentiles=_percentiles(np.concatenate(acc_all)) if acc_all else {},
                  skipped=manifest.get("skipped", []))
    report["text"] = _format(report)
    return report


def _percentiles(x: np.ndarray) -> dict:
    return {f"p{q}": round(float(np.percentile(x, q)), 3) for q in (1, 50, 90, 99, 99.9)}


def _format(r: dict) -> str:
    lines = [f"{r['folder']}: {r['clips']} clips, {r['frames']:,} frames, {r['hours']} h at 60 Hz, "
             f"{r['subjects']} subjects, {r['nan_count']} non-finite values"]
    for sp, s in r["splits"].items():
        lines.append(f"  {sp:5s} {s['clips']:5d} clips {s['sequences']:6d} seqs "
                     f"{s['frames']:>10,} frames {s['hours']:7.3f} h  subjects: "
                     f"{', '.join(s['subjects'][:8])}{' ...' if len(s['subjects']) > 8 else ''}")
    p = r["acc_magnitude_percentiles"]
    lines.append("  |acc| m/s^2 percentiles: " + ", ".join(f"{k} {v}" for k, v in p.items()))
    if r["skipped"]:
        lines.append(f"  skipped at build: {len(r['skipped'])} files")
    return "\n".join(lines)
