"""``fip-bridge train``: fit FIP (or an ablation, or the TransPose-style peer) to a dataset.

The supervision is the paper's: the T-pose skeleton, the leaf positions (initial and
integrated), all 19 joint positions and the 15 rotations, every target in the root frame
(the pelvis joint's ground-truth rotation, pelvis at the origin) as the network predicts
them. Training samples random windows of ``window`` frames; a window's initial pose is its
own first frame's ground truth, as the reference does (a live run starts from the
calibration pose instead).

Resumable: ``OUT.train.pt`` holds the weights, the optimiser, the step, the sampler's
generator and the metrics so far; ``--resume`` continues bit for bit where it stopped.
Multi-process: launched by ``torchrun`` (``WORLD_SIZE`` > 1) it runs DDP over gloo on CPU
(nccl on GPUs); each rank draws its own windows, rank 0 writes the files.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch import Tensor

from ..body import rotations as R
from ..body.joints import LEAF_JOINTS, POSITION_JOINTS
from ..model import FIP, save_checkpoint
from ..model.stream import architecture
from .shards import read_manifest
from .windows import WindowData, parse_weights

_LEAF_ROWS = [POSITION_JOINTS.index(j) for j in LEAF_JOINTS]
ABLATIONS = {  # name -> FIP constructor arguments (paper, Table 3)
    "none": {}, "no-shape": {"use_shape": False}, "mlp-ik": {"ik": "mlp"},
    "no-shared-integral": {"shared_integral": False},
    "add-shape": {"shape_fusion": "add"},   # the measurement embedding summed, not concatenated
    "no-skeleton-supervision": {},          # the full model, trained without the skeleton loss
}
UNSUPERVISED = {"no-skeleton-supervision": ("skeleton",)}  # ablation -> loss terms left out


@dataclass
class TrainConfig:
    arch: str = "fip"            # "fip" or "transpose"
    ablation: str = "none"       # one of ABLATIONS (fip only)
    epochs: float = 12.0
    batch: int = 32              # windows per step (per process)
    window: int = 200            # frames per window (3.3 s at 60 Hz)
    lr: float = 1e-3
    min_lr: float = 1e-5
    weight_decay: float = 0.0
    position_weight: float = 10.0  # positions in metres vs rotation-matrix entries
    clip_grad: float = 1.0
    seed: int = 0
    val_windows: int = 96
    checkpoint_every: int = 100  # steps
    max_minutes: float = 0.0     # stop (resumably) after this wall time; 0 = no limit
    threads: int = 0             # torch threads; 0 = torch's default
    # window draw shares per corpus family (the rest by frames): see train/windows.py
    family_weights: str = "cmu=0.4,bandai=0.5,reactidle=0.1"
    device: str = "cpu"          # "cuda" on a GPU machine (under torchrun: one GPU per rank)
    amp: bool = False            # bfloat16 autocast: CUDA, or a CPU with AMX (2.3x here, same accuracy)
    # playback-speed augmentation: each window at a log-uniform speed in [lo, hi] (0 0: off)
    speed_range: tuple[float, float] = (0.0, 0.0)
    # upper/lower-body mixing: this share of the windows puts another clip's upper body on
    # the window's legs and root, sensors synthesised anew (train/windows.py ``mixed``)
    body_mixing: float = 0.0
    init: str = ""               # start from this checkpoint's weights (a fine-tune), not random


# --- losses -----------------------------------------------------------------------------

def _frames_mean(err: Tensor, mask: Tensor | None) -> Tensor:
    """Mean of ``err (B, T, ...)`` over the real frames (``mask (B, T)``; None: all)."""
    per_frame = err.flatten(2).mean(-1)
    if mask is None:
        return per_frame.mean()
    m = mask.to(per_frame.dtype)
    return (per_frame * m).sum() / m.sum().clamp(min=1)


def losses(out: dict[str, Tensor], batch: dict[str, Tensor], position_weight: float,
           drop: tuple[str, ...] = ()) -> dict[str, Tensor]:
    """Mean squared errors of every supervised output the model has, over a window's real
    frames; ``total`` weights positions (metres) against rotation-matrix entries and leaves
    out the terms in ``drop`` (an ablation's, ``UNSUPERVISED``: still reported)."""
    pos, mask = batch["pos"], batch.get("mask")
    terms = {
        "joints": _frames_mean((out["joint_positions"] - pos).pow(2), mask),
        "leaves": _frames_mean((out["leaf_positions"] - pos[:, :, _LEAF_ROWS]).pow(2), mask),
        "rotations": _frames_mean((out["global_rotations"].flatten(-2) - batch["rot"]).pow(2), mask),
    }
    if "skeleton" in out:
        terms["skeleton"] = (out["skeleton"] - batch["skeleton"]).pow(2).mean()
    if "initial_leaves" in out:
        terms["initial_leaves"] = (out["initial_leaves"] - pos[:, 0, _LEAF_ROWS]).pow(2).mean()
    terms["total"] = terms["rotations"] + position_weight * sum(
        v for k, v in terms.items() if k != "rotations" and k not in drop)
    return terms


def forward(model, batch: dict[str, Tensor], wants_root: bool | None = None) -> dict[str, Tensor]:
    """The model on a batch of windows; the root sensor only for a model that reads it (the
    TransPose peer). ``wants_root``: for a wrapper (DDP) that hides the model's attribute."""
    if wants_root is None:
        wants_root = getattr(model, "wants_root", False)
    extra = {"root": batch["root"]} if wants_root else {}
    return model(batch["x"], batch["measurements"], batch["initial_pose"], **extra)


@torch.no_grad()
def validate(model, val: dict[str, Tensor], position_weight: float) -> dict[str, float]:
    """Validation losses plus two readable numbers: joint position error (cm) and the mean
    angle error of the 15 rotations (deg), on fixed windows."""
    was = model.training
    model.eval()
    out = forward(model, val)
    model.train(was)
    res = {f"val_{k}": float(v) for k, v in losses(out, val, position_weight).items()}
    mask = val.get("mask")
    res["val_pos_cm"] = float(_frames_mean((out["joint_positions"] - val["pos"]).norm(dim=-1), mask) * 100)
    ang = R.rotation_angle(out["global_rotations"], val["rot"].unflatten(-1, (3, 3)))
    res["val_ang_deg"] = float(_frames_mean(torch.rad2deg(ang), mask))
    return res


# --- the loop ---------------------------------------------------------------------------

def build_model(cfg: TrainConfig):
    if cfg.arch == "fip":
        if cfg.ablation not in ABLATIONS:
            raise ValueError(f"unknown ablation {cfg.ablation!r}; one of {sorted(ABLATIONS)}")
        return FIP(**ABLATIONS[cfg.ablation])
    return architecture(cfg.arch)()


def _init_weights(path: str, model) -> dict:
    """A checkpoint's state dict for ``model``, refused with a clear error when the
    architecture differs (loaded with ``weights_only``, like every checkpoint)."""
    from ..model.stream import load_checkpoint, resolve_checkpoint
    src, _, _ = load_checkpoint(resolve_checkpoint(path))
    want, have = model.state_dict(), src.state_dict()
    bad = sorted(k for k in want if k not in have or have[k].shape != want[k].shape)
    if bad or set(have) - set(want):
        raise ValueError(f"--init {path}: a different architecture ({len(bad)} tensors differ, "
                         f"e.g. {(bad or sorted(set(have) - set(want)))[0]})")
    return have


def _lr(cfg: TrainConfig, step: int, total: int) -> float:
    warm = min(200, total // 20 + 1)
    if step < warm:
        return cfg.lr * (step + 1) / warm
    t = (step - warm) / max(1, total - warm)
    return cfg.min_lr + 0.5 * (cfg.lr - cfg.min_lr) * (1 + math.cos(math.pi * min(1.0, t)))


def _dist() -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return (dist.get_rank(), world) if world > 1 else (0, 1)


def train(data: str | Path, out: str | Path, cfg: TrainConfig, resume: bool = False,
          progress: bool = True, max_sequences: int | None = None,
          stop_after: int | None = None) -> dict:
    """Train and write ``out`` (the model checkpoint), ``out.train.pt`` (resume state),
    ``out.metrics.jsonl`` and ``out.png``; returns the last metrics row. ``stop_after``
    stops (resumably) after that many steps of this run."""
    speeds = tuple(cfg.speed_range) if cfg.speed_range[0] > 0 else None
    if speeds is not None and not 0 < speeds[0] <= speeds[1]:  # before minutes of loading
        raise ValueError(f"speed range {speeds}: write LO HI with 0 < LO <= HI, e.g. 0.8 1.25")
    if not 0.0 <= cfg.body_mixing <= 1.0:
        raise ValueError(f"body mixing {cfg.body_mixing}: a share of the windows, 0 to 1")
    rank, world = _dist()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    out = Path(out)
    state_path, log_path = out.with_suffix(".train.pt"), out.with_suffix(".metrics.jsonl")
    torch.manual_seed(cfg.seed)
    manifest = read_manifest(data)
    shares = parse_weights(cfg.family_weights)
    peer = cfg.arch != "fip"   # the TransPose peer also reads the root sensor
    train_set = WindowData(data, "train", max_sequences, shares, root=peer, poses=cfg.body_mixing > 0)
    val_split = "val" if manifest["shards"].get("val") else "train"
    val_set = WindowData(data, val_split, max_sequences, shares, root=peer)
    device = torch.device(cfg.device)
    if device.type == "cuda" and world > 1:
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", rank)))
        torch.cuda.set_device(device)
    val = {k: v.to(device) for k, v in val_set.fixed_windows(cfg.val_windows, cfg.window, cfg.seed).items()}
    if rank == 0 and progress:
        print(f"train: {train_set.frames:,} frames, window draws by family {train_set.family_shares()}")

    model = build_model(cfg)
    if cfg.init and not (resume and state_path.is_file()):
        model.load_state_dict(_init_weights(cfg.init, model))
        if rank == 0 and progress:
            print(f"train: starting from the weights of {cfg.init}")
    model = model.to(device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    gen = torch.Generator().manual_seed(cfg.seed * 1000 + rank)
    steps_per_epoch = max(1, train_set.frames // (cfg.batch * cfg.window * world))
    total = max(1, int(round(cfg.epochs * steps_per_epoch)))
    step, history, elapsed = 0, [], 0.0
    if resume and state_path.is_file():
        st = torch.load(state_path, map_location="cpu", weights_only=True)
        model.load_state_dict(st["model"])
        opt.load_state_dict(st["optimizer"])
        step, history, elapsed = st["step"], json.loads(st["history"]), st["elapsed"]
        if "torch_rng" in st:  # dropout draws from the global generator
            torch.set_rng_state(st["torch_rng"])
        if rank == 0:
            gen.set_state(st["generator"])
        else:  # only rank 0's generator is saved; the others restart from (seed, rank, step)
            gen.manual_seed(cfg.seed * 1000 + rank + 7919 * step)
        if json.loads(st["config"]) != json.loads(json.dumps(asdict(cfg))):
            print(f"note: resuming {state_path} with a changed configuration")
    ddp = (torch.nn.parallel.DistributedDataParallel(
        model, device_ids=[device.index] if device.type == "cuda" else None)
        if world > 1 else model)
    model.train()

    bar = None
    if progress and rank == 0:
        from tqdm import tqdm
        bar = tqdm(total=total, initial=step, unit="step", dynamic_ncols=True,
                   desc=f"train {cfg.arch}/{cfg.ablation}")
    t0, running, last, first = time.monotonic() - elapsed, {}, {}, step
    plotted = [-1]   # len(history) the PNG shows: it changes only at epoch ends

    def save() -> None:
        if rank != 0:
            return
        meta = {"arch": cfg.arch, "ablation": cfg.ablation, "step": step, "epochs_done":
                round(step / steps_per_epoch, 3), "train_frames": train_set.frames,
                "wall_s": round(time.monotonic() - t0, 1), "world_size": world}
        save_checkpoint(out, model, asdict(cfg), {"training": meta, "last": last})
        tmp = state_path.with_suffix(".tmp")
        torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(), "step": step,
                    "generator": gen.get_state(), "torch_rng": torch.get_rng_state(), "history": json.dumps(history),
                    "config": json.dumps(asdict(cfg)), "elapsed": time.monotonic() - t0}, tmp)
        os.replace(tmp, state_path)
        if len(history) != plotted[0]:   # redrawing an unchanged plot cost 0.8 s a checkpoint
            _plot(history, out.with_suffix(".png"), f"{cfg.arch} {cfg.ablation}")
            plotted[0] = len(history)

    while step < total:
        for g in opt.param_groups:
            g["lr"] = _lr(cfg, step, total)
        batch = {k: v.to(device, non_blocking=True)
                 for k, v in train_set.sample(cfg.batch, cfg.window, gen, speeds, cfg.body_mixing).items()}
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=cfg.amp):
            out_b = forward(ddp, batch, wants_root=getattr(model, "wants_root", False))
        terms = losses({k: v.float() for k, v in out_b.items()}, batch, cfg.position_weight,
                       UNSUPERVISED.get(cfg.ablation, ()))
        opt.zero_grad(set_to_none=True)
        terms["total"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.clip_grad)
        opt.step()
        step += 1
        for k, v in terms.items():
            running[k] = running.get(k, 0.0) + float(v.detach())
        n_run = running.setdefault("_n", 0) + 1
        running["_n"] = n_run
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{float(terms['total'].detach()):.4f}")
        epoch_end = step % steps_per_epoch == 0 or step == total
        timed_out = (cfg.max_minutes > 0 and time.monotonic() - t0 > cfg.max_minutes * 60) or (
            stop_after is not None and step - first >= stop_after)
        if epoch_end or step % cfg.checkpoint_every == 0 or timed_out:
            if epoch_end or timed_out:
                row = {"step": step, "epoch": round(step / steps_per_epoch, 3),
                       "lr": opt.param_groups[0]["lr"], "wall_s": round(time.monotonic() - t0, 1)}
                row.update({f"train_{k}": v / n_run for k, v in running.items() if k != "_n"})
                row.update(validate(model, val, cfg.position_weight))
                history.append(row)
                last = row
                running = {}
                if rank == 0:
                    with log_path.open("a") as f:
                        f.write(json.dumps(row) + "\n")
                    if bar is not None:
                        bar.write(f"epoch {row['epoch']:.2f}: train {row['train_total']:.4f} "
                                  f"val {row['val_total']:.4f} pos {row['val_pos_cm']:.2f} cm "
                                  f"ang {row['val_ang_deg']:.2f} deg")
            save()
            if timed_out:
                if bar is not None:
                    bar.write(f"stopped at step {step}/{total}; --resume continues")
                break
    if bar is not None:
        bar.close()
    if world > 1:
        dist.barrier()
        dist.destroy_process_group()
    return {"step": step, "total_steps": total, "done": step >= total, **last}


def _plot(history: list[dict], png: Path, title: str) -> None:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    if not history:
        return
    ep = [h["epoch"] for h in history]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    axes[0].semilogy(ep, [h["train_total"] for h in history], label="train")
    axes[0].semilogy(ep, [h["val_total"] for h in history], label="val")
    axes[0].set(xlabel="epoch", ylabel="loss", title=f"{title}: total loss")
    axes[0].legend()
    axes[1].plot(ep, [h["val_pos_cm"] for h in history])
    axes[1].set(xlabel="epoch", ylabel="cm", title="val joint position error")
    axes[2].plot(ep, [h["val_ang_deg"] for h in history])
    axes[2].set(xlabel="epoch", ylabel="deg", title="val rotation error (15 joints)")
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)
