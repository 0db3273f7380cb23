"""``fip-bridge evaluate``: a checkpoint scored with the paper's metrics, per corpus and overall.

The evaluation set is either built from motion files exactly as the dataset builder does
(``ClipProcessor``: import, retarget, 60 Hz, the subject's own skeleton, synthetic IMUs with
the seeded corruption model; AMASS ``.npz`` with an SMPL model; DIP-IMU ``.pkl`` with its
real sensors) or read from a dataset split. The network runs through its streaming API,
frame by frame as a live performer would, with many sequences batched as performers:
sequences are sorted by length and cut into batches of about ``batch_frames`` padded
frames (the padding repeats each sequence's last frame and is masked out). The initial pose
is the ground truth's first frame (root-relative globals of ``REGRESSED_JOINTS``), as the
paper's reference evaluation. Metric definitions: ``fip_bridge.train.metrics``.

``seconds`` / ``frames_per_second`` time the streaming and the metrics (not building the
set, ``build_seconds``). The network's LSTMs dominate: on one core of the 2-core project
machine the 1.09-hour test split (235,014 frames) takes about 4 minutes.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from ..body import rotations as R
from ..body.shapes import BodyTable
from ..imu.normalization import root_sensor
from ..model.runners import make_runner
from ..model.stream import load_checkpoint, resolve_checkpoint
from .metrics import METRICS, UNITS, Accumulator, frame_errors
from .sequence import EvalSequence

FPS = 60.0


# EvalSequence lives in sequence.py (below both this module and dip.py, which make them)


def _mat(q) -> torch.Tensor:
    return R.quat_to_matrix(torch.as_tensor(np.asarray(q), dtype=torch.float32))


def from_record(seq: dict) -> EvalSequence:
    """A dataset-builder record (``ClipProcessor`` output or a shard sequence)."""
    return EvalSequence(
        name=str(seq["seq_clip"]), corpus=str(seq["seq_corpus"]),
        imu_norm=torch.as_tensor(np.asarray(seq["imu_norm"], dtype=np.float32)),
        gt_local=_mat(seq["local_rot"]),
        rest_joints=torch.as_tensor(np.asarray(seq["rest_joints"], dtype=np.float32)),
        measurements=torch.as_tensor(np.asarray(seq["measurements"], dtype=np.float32)),
        body=int(seq["seq_body"]),
        imu_root=root_sensor(_mat(seq["imu_ori"]), torch.as_tensor(np.asarray(seq["imu_acc"], dtype=np.float32))))


def dataset_sequences(folder, split: str = "test", limit: int | None = None,
                      acc_smoothing: int | None = None, seed: int = 0,
                      corpus: str | None = None, own_only: bool = False):
    """A dataset split's sequences; with ``acc_smoothing`` their IMUs are synthesised anew
    from the poses with that stencil (``None``: the stored ones). ``corpus`` keeps one
    corpus; ``own_only`` only the clips as captured (own skeleton, not mirrored)."""
    from .dataset import resynthesize
    from .shards import iter_sequences
    count = 0
    for seq in iter_sequences(folder, split):
        if corpus is not None and str(seq["seq_corpus"]) != corpus:
            continue
        if own_only and (int(seq["seq_body"]) != -1 or str(seq["seq_clip"]).endswith("~mirror")):
            continue
        if limit is not None and count >= limit:
            return
        count += 1
        if acc_smoothing is not None:
            seq.update(resynthesize(seq, acc_smoothing, seed))
        yield from_record(seq)


def _process_retargeted(proc, clip) -> dict:
    """``ClipProcessor`` for a clip that needs no retargeting (AMASS): the same steps after
    ``retarget`` (60 Hz, glitch trimming, own skeleton, IMUs, corruption, normalisation)."""
    return proc(clip)[1][0]


def source_sequences(sources, seed: int = 0, joint_map: str | None = None,
                     limit: int | None = None, smpl_model: str | None = None,
                     on_error=None, acc_smoothing: int = 4, performers: str | None = None):
    """Evaluation sequences from motion files (BVH/ASF/AMC, AMASS ``.npz``, DIP ``.pkl``;
    files, folders, archives), each on its subject's own skeleton with the seeded
    corruption model and acceleration stencil ``acc_smoothing``. ``performers`` ("test",
    "val", "train") keeps only the clips of performers in that split for the shipped model
    (``dataset.in_split``: test also takes people the corpus never had). A file that fails
    calls ``on_error(path, exception)`` (default: raise); at most ``limit`` sequences."""
    from ..body.smpl import SmplModel
    from ..motion.amass import is_amass, load_amass
    from ..motion.files import load_motions
    from .dataset import ClipProcessor, in_split, subject_key
    from .dip import load_dip
    amass, dip, other = [], [], []
    for s in map(Path, sources):
        if s.is_dir():  # its BVH/ASF/AMC go through the loader's own walk (asf before amc)
            amass += sorted(f for f in s.rglob("*.npz") if is_amass(f))
            dip += sorted(f for f in s.rglob("*.pkl") if f.is_file())
            other.append(str(s))
        else:
            {".npz": amass, ".pkl": dip}.get(s.suffix.lower(), other).append(str(s))
    smpl = SmplModel.load(smpl_model) if smpl_model else None
    if amass and smpl is None:
        raise ValueError("AMASS .npz sources need an SMPL model file (--smpl-model)")
    proc = ClipProcessor(0, seed, joint_map, acc_smoothing=(acc_smoothing,))
    on_error = on_error or _raise
    wanted = lambda meta: performers is None or in_split(subject_key(meta), performers)

    def makers():
        for f in amass:
            yield str(f), lambda f=f: from_record(_process_retargeted(proc, load_amass(f, smpl)))
        for f in dip:
            yield str(f), lambda f=f: load_dip(f, smpl, table=proc.table)
        if other:
            for src in load_motions(other, on_error=on_error):
                if wanted(src.meta):
                    yield src.path, lambda src=src: from_record(proc(src)[1][0])

    count = 0
    for name, make in makers():
        if limit is not None and count >= limit:
            return
        try:
            seq = make()
        except (ValueError, KeyError) as e:
            on_error(name, e)
            continue
        count += 1
        yield seq


def _raise(path, exc):
    raise exc


def average_measurements(table: BodyTable) -> dict[int, torch.Tensor]:
    """The table's mean height/arm/leg per sex: the paper's "average shape" input."""
    out = {}
    for sex in (0, 1):
        rows = table.measurements[table.measurements[:, 0].round() == sex]
        out[sex] = rows.mean(0) if len(rows) else table.measurements.mean(0)
        out[sex][0] = float(sex)
    return out


def _batches(seqs: list[EvalSequence], batch_frames: int, max_batch: int):
    order = sorted(range(len(seqs)), key=lambda i: -len(seqs[i]))
    batch: list[int] = []
    for i in order:
        longest = len(seqs[batch[0]]) if batch else len(seqs[i])
        if batch and ((len(batch) + 1) * longest > batch_frames or len(batch) >= max_batch):
            yield batch
            batch = []
        batch.append(i)
    if batch:
        yield batch


@torch.no_grad()
def run_model(model, seqs: list[EvalSequence], average_shape: bool = False,
              batch_frames: int = 32768, max_batch: int = 256, table: BodyTable | None = None,
              progress=None, runner: str = "eager", threads: int = 1):
    """Yield ``(sequence, local (T, 24, 3, 3), global15 (T, 15, 3, 3))`` predictions, running
    the streaming runner one frame per step over batches of performers. A runner with
    ``delay`` d outputs input frame ``k - d`` at step ``k``; it is flushed by feeding the
    last frame d more times. ``runner`` (``model.runners``): ``eager`` is the reference;
    the server's runners score exactly the maths the server runs."""
    avg = average_measurements(table or BodyTable.load()) if average_shape else None
    stream = make_runner(model, runner, threads)   # reset per batch: any number of rows
    for batch in _batches(seqs, batch_frames, max_batch):
        group = [seqs[i] for i in batch]
        steps, n = len(group[0]), len(group)
        x = torch.empty(n, steps, 5, 12)
        root = torch.zeros(n, steps, 12) if getattr(stream, "wants_root", False) else None
        for b, s in enumerate(group):
            x[b, :len(s)] = s.imu_norm
            x[b, len(s):] = s.imu_norm[-1]
            if root is not None:
                root[b, :len(s)] = s.imu_root
                root[b, len(s):] = s.imu_root[-1]
        meas = torch.stack([s.measurements for s in group]).float()
        if avg is not None:
            meas = torch.stack([avg[int(m[0].round())] for m in meas])
        lens = torch.tensor([len(s) for s in group])
        delay = int(getattr(stream, "delay", 0))
        stream.reset(meas, torch.stack([s.initial_pose() for s in group]))
        local = torch.empty(n, steps, 24, 3, 3)
        glob = torch.empty(n, steps, 15, 3, 3)
        for k in range(steps + delay):
            at = min(k, steps - 1)
            out = stream.step(x[:, at].contiguous()) if root is None else stream.step(x[:, at], root[:, at])
            t = k - delay
            if t >= 0:
                local[:, t], glob[:, t] = out["local_rotations"], out["global_rotations"]
            if progress is not None and t >= 0:
                progress(int((lens > t).sum()))
        for b, s in enumerate(group):
            yield s, local[b, :len(s)], glob[b, :len(s)]


def evaluate_model(model, seqs, average_shape: bool = False, keep: bool = False,
                   table: BodyTable | None = None, progress: bool = False, **run_kw) -> dict:
    """Metrics of ``model`` over ``seqs``: overall and ``per_corpus``; with ``keep`` the
    per-frame values stay in ``result["_accumulators"]`` for ``report.write_report``."""
    seqs = list(seqs)
    if not seqs:
        raise ValueError("no evaluation sequences (every source failed or was empty)")
    table = table or BodyTable.load()
    bar = _bar(progress, sum(len(s) for s in seqs))
    per: dict[str, Accumulator] = {}
    seq_means: list[dict] = []
    t0 = time.perf_counter()
    for s, local, glob in run_model(model, seqs, average_shape, table=table,
                                    progress=bar.update if bar else None, **run_kw):
        mesh = None
        if s.body >= 0 and table.has_mesh and s.body < len(table):
            mesh = (table.rest_vertices(s.body), table.mesh_weights)
        err = frame_errors(local, glob, s.gt_local, s.rest_joints, FPS, mesh)
        per.setdefault(s.corpus, Accumulator(keep)).add(err)
        one = Accumulator()
        one.add(err)
        seq_means.append(one.summary())
    secs = time.perf_counter() - t0
    if bar:
        bar.close()
    overall = Accumulator(keep)
    for acc in per.values():
        overall.merge(acc)
    result = overall.summary()
    result.update(sequences=len(seqs), seconds=round(secs, 2),
                  frames_per_second=round(overall.frames / max(secs, 1e-9)),
                  average_shape=bool(average_shape),
                  per_corpus={c: a.summary() for c, a in sorted(per.items())},
                  per_sequence_mean=_sequence_mean(seq_means))
    if keep:
        result["_accumulators"] = {"overall": overall, **dict(sorted(per.items()))}
    return result


def _sequence_mean(rows: list[dict]) -> dict:
    """Each metric averaged over sequences (the paper's overall), not over frames."""
    out = {}
    for k in METRICS:
        vals = [r[k] for r in rows if r.get(k) is not None]
        out[k] = round(float(np.mean(vals)), 4) if vals else None
    return out


def evaluate_checkpoint(path="default", sources=None, data: str | None = None,
                        split: str = "test", seed: int = 0, limit: int | None = None,
                        average_shape: bool = False, report: str | None = None,
                        smpl_model: str | None = None, joint_map: str | None = None,
                        progress: bool = False, acc_smoothing: int | None = None,
                        performers: str | None = None, corpus: str | None = None,
                        own_only: bool = False, **run_kw) -> dict:
    """Load a checkpoint (``"default"`` or a path), build or read the evaluation set, score
    it; with ``report`` a folder, also write the per-joint CSV and violin plots there."""
    ckpt = resolve_checkpoint(path)
    model, _, _ = load_checkpoint(ckpt)
    skipped: list[dict] = []
    if data is None and acc_smoothing is None:
        acc_smoothing = 4   # motion files are synthesised as the dataset builder's default
    t0 = time.perf_counter()
    if data is not None:
        seqs = list(dataset_sequences(data, split, limit, acc_smoothing, seed, corpus, own_only))
    elif sources:
        seqs = list(source_sequences(sources, seed, joint_map, limit, smpl_model,
                                     on_error=lambda p, e: skipped.append(
                                         {"file": str(p), "error": f"{type(e).__name__}: {e}"}),
                                     acc_smoothing=acc_smoothing, performers=performers))
    else:
        raise ValueError("give --source PATH... or --data DIR")
    build = time.perf_counter() - t0
    result = evaluate_model(model, seqs, average_shape, keep=report is not None,
                            progress=progress, **run_kw)
    result.update(checkpoint=str(ckpt), runner=run_kw.get("runner", "eager"), skipped=skipped,
                  build_seconds=round(build, 2),
                  evaluation_set={"data": data, "split": split, "acc_smoothing": acc_smoothing,
                                  "corpus": corpus, "own_only": own_only}
                  if data else {"sources": [str(s) for s in sources], "seed": seed,
                                "acc_smoothing": acc_smoothing,
                                "performers": performers})
    accs = result.pop("_accumulators", None)
    if report is not None:
        from .report import write_report
        result["report"] = write_report(report, accs, result)
    result["text"] = format_result(result)
    return result


def format_result(r: dict) -> str:
    fmt = lambda v: "   -  " if v is None else f"{v:6.2f}"
    head = f"{'':14s}" + "".join(f"{m:>8s}" for m in METRICS) + f"{'frames':>10s}"
    units = f"{'':14s}" + "".join(f"{UNITS[m]:>8s}" for m in METRICS)
    lines = [f"{r['checkpoint']}: {r['sequences']} sequences, {r['frames']:,} frames in "
             f"{r['seconds']:.1f} s ({r['frames_per_second']:,} frames/s; set built in "
             f"{r.get('build_seconds', 0):.1f} s)"
             + (", average shape" if r["average_shape"] else ""), head, units]
    rows = list(r["per_corpus"].items()) + [("overall", r)]
    for name, m in rows:
        lines.append(f"{name[:14]:14s}" + "".join(f"  {fmt(m[k])}" for k in METRICS)
                     + f"{m['frames']:>10,}")
    if r.get("per_sequence_mean"):
        m = r["per_sequence_mean"]
        lines.append(f"{'per sequence':14s}" + "".join(f"  {fmt(m[k])}" for k in METRICS)
                     + f"{r['sequences']:>10,} seq")
    if r.get("Jitter_gt") is not None:
        lines.append(f"ground truth's own jitter {r['Jitter_gt']:.2f} km/s^3")
    if r.get("skipped"):
        lines.append(f"skipped {len(r['skipped'])} files: "
                     + "; ".join(s["error"] for s in r["skipped"][:5]))
    if r.get("report"):
        lines.append(f"report: {', '.join(r['report']['files'])}")
    return "\n".join(lines)


def _bar(enabled: bool, total: int):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, unit=" frames", unit_scale=True, desc="evaluate")
