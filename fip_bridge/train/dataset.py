"""``fip-bridge dataset build``: motion files -> SMPL-24 clips -> bodies -> virtual IMUs -> shards.

Per clip: import, retarget, resample to 60 Hz; with ``mirror`` also its left-right mirror
image (a new sequence of the same performer); pair each with the subject's own skeleton and
``bodies`` bodies drawn from the body table; pose each by forward kinematics, synthesise
the six IMUs (each sequence's acceleration stencil drawn from ``acc_smoothing``), corrupt
them (seeded by clip and body) and normalise as FIP does. Clips are processed in worker
processes; shards are grouped by performer, and the split (by performer, so no performer is
in two splits) is chosen once every group's size is known: the ``HOLDOUT`` performers first,
then whole groups by frame fraction for families it does not name.
"""

from __future__ import annotations

import itertools
import json
import multiprocessing as mp
import re
import time
import zlib
from pathlib import Path

import numpy as np
import torch

from ..body import kinematics as K
from ..body import rotations as R
from ..body.frames import mirror_x_matrix, mirror_x_position
from ..body.joints import MIRROR_JOINTS
from ..body.shapes import BodyTable, skeleton_h0
from ..imu.corruption import CorruptionConfig, corrupt
from ..imu.normalization import normalize
from ..imu.synthesis import synthesize_imu
from ..motion.files import load_motions
from ..motion.clip import own_measurements, smpl_clip
from ..motion.retarget import JointMap, Retargeted
from ..motion.source import SourceMotion
from .shards import SPLITS, ShardWriter

SPLIT_FRACTIONS = {"test": 0.12, "val": 0.06}  # of each corpus family's frames
# Performers held out of training, by group key (family:subject). The headline test is made
# of people the model never saw: whole CMU subjects (ASF/AMC and BVH together), CMU's salsa
# couple, ReActIdle people. Bandai has no actor ids, so its held-out styles (by fraction)
# measure unseen content and style of the same three actors.
HOLDOUT = {
    "test": ("cmu:03", "cmu:14", "cmu:salsa", "reactidle:001", "reactidle:007", "reactidle:012",
             "hdm05:dg"),
    "val": ("cmu:10", "cmu:16", "reactidle:004", "reactidle:009", "hdm05:mm"),
}
# The shipped model's split of the open corpus beyond HOLDOUT (checked against the builder's
# split by tests/test_honest_data.py): the groups it trained on, and Bandai's styles held out
# by fraction. ``evaluate --performers test`` thereby also keeps people the corpus never had
# (CMU subjects 05-07 left it on 2026-12-15: they are part of a hidden set).
TRAINED = frozenset({
    *(f"bandai:{s}" for s in ("active", "angry", "chimpira", "elderly", "feminine", "happy",
                               "masculine", "masculinity", "musical", "normal", "not-confident",
                               "proud", "sad", "tired")),
    *(f"cmu:{s}" for s in ("02", "08", "09", "12", "13", "indian", "martial")),
    *(f"reactidle:{s}" for s in ("000", "002", "003", "008", "010", "011", "013", "014", "015")),
    *(f"hdm05:{s}" for s in ("bd", "bk", "tr")),
})
HELD_BY_FRACTION = {"bandai:exhausted": "val", **{f"bandai:{s}": "test" for s in (
    "childish", "giant", "old", "youthful")}}


def in_split(group: str, split: str) -> bool:
    """Is performer ``group`` in ``split`` for the shipped model? A group the corpus never
    had (in none of the tables above) was never trained on, so it counts as test."""
    if group in TRAINED:
        return split == "train"
    for sp in ("val", "test"):
        if group in HOLDOUT[sp] or HELD_BY_FRACTION.get(group) == sp:
            return split == sp
    return split == "test"


def family(corpus: str) -> str:
    """Corpora that share performers split together (the CMU conversions share clips)."""
    return corpus.split("-")[0]


def subject_key(meta: dict) -> str:
    return f"{family(meta.get('corpus', 'custom'))}:{meta.get('subject', 'unknown')}"


def _seed(*parts) -> int:
    return zlib.crc32("/".join(map(str, parts)).encode())


def _quat(m: torch.Tensor) -> np.ndarray:
    return R.matrix_to_quat(m).numpy().astype(np.float32)


def mirror_clip(clip: Retargeted) -> Retargeted:
    """The clip's left-right mirror image: X reflected, left and right joints swapped."""
    sw = list(MIRROR_JOINTS)
    return Retargeted(f"{clip.name}~mirror", mirror_x_matrix(clip.local_rot[:, sw]),
                      mirror_x_position(clip.root_pos), mirror_x_position(clip.rest_joints[sw]),
                      clip.fps, dict(clip.meta))


def sensor_inputs(glob: torch.Tensor, pos: torch.Tensor, n: int, corruption: CorruptionConfig,
                  g: torch.Generator):
    """Posed clip -> corrupted IMUs and FIP's normalised input; ``n`` the acceleration
    stencil (1: instantaneous, as a real accelerometer; 4: the peers' smoothed synthesis)."""
    imu = synthesize_imu(glob, pos, n=n)
    ori, acc = corrupt(imu.ori, imu.acc, corruption, g)
    return ori, acc, normalize(ori, acc)


def resynthesize(seq: dict, n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """A stored sequence's sensors made anew from its poses with stencil ``n`` and the seeded
    corruption model (e.g. instantaneous acceleration for a realistic test): its
    ``imu_ori``, ``imu_acc`` and ``imu_norm``, as the builder stores them."""
    glob = R.quat_to_matrix(torch.as_tensor(np.asarray(seq["global_rot"], dtype=np.float32)))
    pos = torch.as_tensor(np.asarray(seq["joint_pos"], dtype=np.float32))
    g = torch.Generator().manual_seed(_seed(seed, seq["seq_corpus"], seq["seq_clip"],
                                            int(seq["seq_body"]), "resynth"))  # same errors for every n
    ori, acc, norm = sensor_inputs(glob, pos, n, CorruptionConfig(), g)
    return {"imu_ori": _quat(ori), "imu_acc": acc.numpy(), "imu_norm": norm.x.numpy()}


class ClipProcessor:
    """Everything one clip needs; built once per worker process."""

    def __init__(self, bodies: int, seed: int, joint_map: str | None, mirror: bool = False,
                 acc_smoothing: tuple[int, ...] = (4,)):
        self.table = BodyTable.load()
        self.bodies, self.seed, self.mirror = bodies, seed, mirror
        self.acc_smoothing = tuple(int(n) for n in acc_smoothing)
        self.jmap = JointMap.load(joint_map) if joint_map else None
        self.corruption = CorruptionConfig()

    def __call__(self, src: SourceMotion | Retargeted) -> tuple[str, list[dict], dict]:
        """A source clip (retargeted here) or one already on SMPL-24 (AMASS), with its
        own skeleton and ``bodies`` table bodies."""
        clip, fid = smpl_clip(src, self.jmap)
        seqs = []
        for variant in ([clip, mirror_clip(clip)] if self.mirror else [clip]):
            seqs += self.variant(src, variant)
        return subject_key(src.meta), seqs, dict(fid, frames=int(clip.local_rot.shape[0]))

    def variant(self, src, clip) -> list[dict]:
        """The clip on its subject's own skeleton and on ``bodies`` table bodies."""
        own_rest = clip.rest_joints.double()
        own_meas = own_measurements(own_rest, self.table)
        if src.meta.get("sex") is not None:  # AMASS knows the subject's gender
            own_meas[0] = float(src.meta["sex"])
        g = torch.Generator().manual_seed(_seed(self.seed, src.meta.get("corpus"), clip.name))
        picks = torch.randint(len(self.table), (self.bodies,), generator=g).tolist()
        seqs = [self.sequence(src, clip, -1, own_rest, own_meas, own_rest)]
        for b in picks:
            rest = torch.as_tensor(self.table.rest_joints[b], dtype=torch.float64)
            meas = torch.as_tensor(self.table.measurements[b], dtype=torch.float64)
            seqs.append(self.sequence(src, clip, b, rest, meas, own_rest))
        return seqs

    def sequence(self, src, clip, body: int, rest, meas, own_rest) -> dict:
        leg = lambda r: (r[4] - r[1]).norm() + (r[7] - r[4]).norm()
        root = clip.root_pos.double() * (leg(rest) / leg(own_rest))  # a bigger body strides further
        glob, pos = K.forward_kinematics(clip.local_rot.double(), rest - rest[0], root)
        glob, pos = glob.float(), pos.float()
        g = torch.Generator().manual_seed(_seed(self.seed, src.meta.get("corpus"), clip.name, body))
        n = self.acc_smoothing[int(torch.randint(len(self.acc_smoothing), (1,), generator=g))]
        ori, acc, norm = sensor_inputs(glob, pos, n, self.corruption, g)
        return {
            "seq_clip": clip.name,
            "seq_subject": subject_key(src.meta), "seq_acc_n": np.int64(n),
            "seq_corpus": src.meta.get("corpus", "custom"),
            "seq_licence": src.meta.get("licence", "unknown"),
            "seq_body": np.int64(body),
            "measurements": meas.numpy().astype(np.float32),
            "skeleton": skeleton_h0(rest).numpy().astype(np.float32),
            "rest_joints": rest.numpy().astype(np.float32),
            "imu_ori": _quat(ori), "imu_acc": acc.numpy(), "imu_norm": norm.x.numpy(),
            "local_rot": _quat(clip.local_rot), "global_rot": _quat(glob), "joint_pos": pos.numpy(),
        }


_worker: ClipProcessor | None = None


def _init_worker(bodies, seed, joint_map, mirror, acc_smoothing):
    global _worker
    torch.set_num_threads(1)
    _worker = ClipProcessor(bodies, seed, joint_map, mirror, acc_smoothing)


def _run(src: SourceMotion | Retargeted):
    try:
        return "ok", _worker(src)
    except Exception as e:  # one bad clip never stops the build
        return "error", (src.path, f"{type(e).__name__}: {e}")


def _amass_clips(paths: list[str], smpl_model: str | None, on_error):
    from ..body.smpl import SmplModel
    from ..motion.amass import load_amass
    if smpl_model is None:
        raise ValueError("AMASS .npz sources need an SMPL model file (--smpl-model)")
    smpl = SmplModel.load(smpl_model)
    for path in paths:
        try:
            yield load_amass(path, smpl)
        except Exception as e:  # one bad file never stops the build
            on_error(path, e)


def assign_splits(group_frames: dict[str, int], seed: int,
                  holdout: dict[str, tuple[str, ...]] | None = None) -> dict[str, str]:
    """Groups named in ``holdout`` (default ``HOLDOUT``) go to their split and the rest of
    their family trains. Every other family: in a seeded order, whole groups to test, then
    val, until each holds its fraction of the family's frames; the rest train. A family with
    a single group trains only."""
    holdout = HOLDOUT if holdout is None else holdout
    fixed = {g: sp for sp, gs in holdout.items() for g in gs}
    out: dict[str, str] = {}
    fams: dict[str, list[str]] = {}
    for g in group_frames:
        fams.setdefault(g.split(":")[0], []).append(g)
    for fam, groups in sorted(fams.items()):
        if any(g in fixed for g in groups):
            out.update({g: fixed.get(g, "train") for g in groups})
            continue
        groups.sort(key=lambda g: _seed(seed, g))
        total = sum(group_frames[g] for g in groups)
        filled = {"test": 0, "val": 0}
        for g in groups:
            split = "train"
            if len(groups) > 1:
                for s in ("test", "val"):
                    if filled[s] < SPLIT_FRACTIONS[s] * total and (s == "test" or len(groups) > 2):
                        split = s
                        break
            if split != "train":
                filled[split] += group_frames[g]
            out[g] = split
        if all(v != "train" for g, v in out.items() if g in groups):
            out[groups[-1]] = "train"
    return out


def build_dataset(sources, out, bodies: int = 1, seed: int = 0, joint_map: str | None = None,
                  workers: int = 2, shard_frames: int = 200_000, progress: bool = True,
                  limit: int | None = None, smpl_model: str | None = None,
                  mirror: bool = False, acc_smoothing: tuple[int, ...] = (4,)) -> dict:
    """Build a dataset folder from motion files (BVH, ASF/AMC, archives, folders) and AMASS
    ``.npz`` files (which need ``smpl_model``, the user's SMPL model file)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for stale in list(out.glob("*.npz")) + list(out.glob("manifest.json")):
        stale.unlink()  # a rebuild replaces the folder's dataset whole
    t0 = time.time()
    skipped: list[dict] = []
    on_error = lambda path, exc: skipped.append({"file": str(path), "error": str(exc)})
    amass = [str(s) for s in sources if str(s).lower().endswith(".npz")]
    motions = load_motions([str(s) for s in sources if str(s) not in amass], on_error=on_error)
    if amass:
        motions = itertools.chain(motions, _amass_clips(amass, smpl_model, on_error))
    if limit:
        motions = (m for i, m in zip(range(limit), motions))
    writers: dict[str, ShardWriter] = {}
    fids: dict[str, list[dict]] = {}
    clips = 0
    bar = _Progress(progress)
    ctx = mp.get_context("spawn")  # fork after torch has run can deadlock
    with ctx.Pool(workers, _init_worker, (bodies, seed, joint_map, mirror, acc_smoothing)) as pool:
        for status, payload in pool.imap(_run, motions, chunksize=2):
            if status == "error":
                on_error(*payload)
                bar.update(0, skipped=len(skipped))
                continue
            group, seqs, fid = payload
            w = writers.get(group)
            if w is None:
                w = writers[group] = ShardWriter(out, re.sub(r"[^A-Za-z0-9_-]+", "_", group),
                                                 shard_frames)
            for s in seqs:
                w.add(s)
            fids.setdefault(seqs[0]["seq_corpus"], []).append(fid)
            clips += 1
            bar.update(fid["frames"] * len(seqs), skipped=len(skipped))
    for w in writers.values():
        w.flush()
    bar.close()
    splits = assign_splits({g: w.frames for g, w in writers.items()}, seed)
    manifest = {
        "format": "fip-bridge-dataset/1", "fps": 60.0, "seed": seed, "bodies": bodies,
        "mirror": mirror, "acc_smoothing": list(acc_smoothing), "holdout": HOLDOUT,
        "sources": [str(s) for s in sources],
        "shards": {sp: sorted(f for g, w in writers.items() if splits[g] == sp for f in w.files)
                   for sp in SPLITS},
        "groups": {g: {"split": splits[g], "frames": w.frames} for g, w in sorted(writers.items())},
        "fidelity": {c: _fidelity_summary(v) for c, v in sorted(fids.items())},
        "skipped": skipped,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2))
    frames = sum(w.frames for w in writers.values())
    secs = time.time() - t0
    summary = {"clips": clips, "sequences_frames": frames, "hours": round(frames / 60 / 3600, 3),
               "seconds": round(secs, 1), "frames_per_second": round(frames / max(secs, 1e-9)),
               "skipped": skipped, "splits": {sp: sum(writers[g].frames for g in writers
                                                      if splits[g] == sp) for sp in SPLITS},
               "fidelity": manifest["fidelity"]}
    text = [f"built {out}: {clips} clips, {frames:,} frames ({summary['hours']} h at 60 Hz) "
            f"in {secs:.0f} s ({summary['frames_per_second']:,} frames/s)",
            "  frames per split: " + ", ".join(f"{k} {v:,}" for k, v in summary["splits"].items())]
    for c, f in manifest["fidelity"].items():
        text.append(f"  retarget fidelity {c}: position mean {f['pos_mean_m'] * 1000:.3f} mm "
                    f"max {f['pos_max_m'] * 1000:.3f} mm, bone direction mean "
                    f"{f['dir_mean_deg']:.4f} deg max {f['dir_max_deg']:.4f} deg")
    if skipped:
        text.append(f"  skipped {len(skipped)} files:")
        text += [f"    {s['error']}" for s in skipped]
    summary["text"] = "\n".join(text)
    return summary


def _fidelity_summary(fids: list[dict]) -> dict:
    w = np.array([f["frames"] for f in fids], dtype=np.float64)
    return {"clips": len(fids),
            "pos_mean_m": float(np.average([f["pos_mean_m"] for f in fids], weights=w)),
            "pos_max_m": max(f["pos_max_m"] for f in fids),
            "dir_mean_deg": float(np.average([f["dir_mean_deg"] for f in fids], weights=w)),
            "dir_max_deg": max(f["dir_max_deg"] for f in fids)}


class _Progress:
    """A tqdm bar over frames written (tqdm is optional: no bar without it)."""

    def __init__(self, enabled: bool):
        self.bar = None
        if enabled:
            try:
                from tqdm import tqdm
                self.bar = tqdm(unit=" frames", unit_scale=True, desc="dataset build")
            except ImportError:
                pass

    def update(self, n: int, **post) -> None:
        if self.bar is not None:
            self.bar.update(n)
            if post:
                self.bar.set_postfix(post, refresh=False)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
