"""Streaming step time per frame of every runner, in one run on one CPU core.

Runners: ``FIPStream`` (eager, the reference), ``FastFIPStream`` on torch, the same step
on ONNX Runtime (if installed), and the TransPose-style peer's online step (its biLSTMs
re-run over a 26-frame window every frame). Each is timed for 1, 8 and 32 performers
batched: wall time of ``step`` per frame after a warm-up, median and p99, plus the
thread's CPU time. Random weights unless a checkpoint is given (the speed does not depend
on the weights).
"""

from __future__ import annotations

import os
import platform
import time
from pathlib import Path

import torch

from ..body.rotations import axis_angle_to_matrix
from .fast import FastFIPStream, onnxruntime_available
from .fip import FIP
from .stream import FIPStream, load_checkpoint, resolve_checkpoint
from .transpose import TransPose

PERFORMERS = (1, 8, 32)
TARGETS_MS = {1: 0.5, 32: 4.0}   # issue 3: median for one performer; 32 batched


def machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info = {"cpu": cpu, "cores": os.cpu_count(), "torch": torch.__version__,
            "python": platform.python_version(), "torch_threads": torch.get_num_threads()}
    try:
        info["load_average_1m"] = os.getloadavg()[0]
    except OSError:
        pass
    if onnxruntime_available():
        import onnxruntime
        info["onnxruntime"] = onnxruntime.__version__
    return info


def random_inputs(batch: int, frames: int, seed: int = 0, batch_first: bool = False):
    """Random but plausible model inputs: IMU frames ``x`` (frames, batch, 5, 12), or
    (batch, frames, 5, 12) with ``batch_first`` (the sequence API), body measurements
    (batch, 4) and a calibration pose (batch, 15, 3, 3). One recipe for benches, the ONNX
    parity check and the tests, so they all exercise the same input ranges."""
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(*((batch, frames) if batch_first else (frames, batch)), 5, 12, generator=g) * 0.5
    meas = torch.stack((torch.arange(batch) % 2, 1.5 + 0.4 * torch.rand(batch, generator=g),
                        0.5 + 0.2 * torch.rand(batch, generator=g),
                        0.7 + 0.2 * torch.rand(batch, generator=g)), -1).float()
    pose = axis_angle_to_matrix(torch.randn(batch, 15, 3, generator=g) * 0.3)
    return x, meas, pose


def time_steps(stream, batch: int, frames: int, warmup: int, seed: int) -> tuple[list, list]:
    """Wall and thread-CPU times (ms) of ``frames`` calls of ``stream.step`` after
    ``warmup`` untimed ones, from a fresh ``reset``."""
    x, meas, pose = random_inputs(batch, frames + warmup, seed)
    # the peer also reads the root sensor (its acceleration, then a rotation: any values time alike)
    extra = (x[:, :, 0],) if getattr(stream, "wants_root", False) else ()
    wall, cpu = [], []
    with torch.inference_mode():
        stream.reset(meas, pose)
        for t in range(frames + warmup):
            c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
            stream.step(x[t], *(e[t] for e in extra))
            t1, c1 = time.perf_counter_ns(), time.thread_time_ns()
            if t >= warmup:
                wall.append((t1 - t0) * 1e-6)
                cpu.append((c1 - c0) * 1e-6)
    return wall, cpu


def _summary(wall: list, cpu: list) -> dict:
    wall, cpu = sorted(wall), sorted(cpu)
    return {"median_ms": wall[len(wall) // 2], "p99_ms": wall[min(len(wall) - 1, int(0.99 * len(wall)))],
            "cpu_median_ms": cpu[len(cpu) // 2], "frames": len(wall)}


def run_bench(checkpoint: str | None = None, frames: int = 300, performers=PERFORMERS,
              seed: int = 0, warmup: int = 20, rounds: int = 3) -> dict:
    """Time every runner; returns a JSON-ready dict with a ``text`` table.

    The frames are split into ``rounds``, and every round times each runner in turn, so a
    burst of load from other processes on a shared machine falls on all runners alike and
    the ratios stay fair; each round re-warms its runner (caches, allocator)."""
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    source = "random weights"
    if checkpoint:
        model, _, _ = load_checkpoint(resolve_checkpoint(checkpoint))
        if not isinstance(model, FIP):
            raise ValueError(f"{checkpoint}: bench model needs a FIP checkpoint, got "
                             f"{type(model).__name__}")
        source = str(checkpoint)
    else:
        model = FIP().eval()
    peer = TransPose().eval()
    runners = [("FIPStream (eager)", FIPStream(model)),
               ("FastFIPStream (torch)", FastFIPStream(model, backend="torch"))]
    if onnxruntime_available():
        runners.append(("ONNX Runtime (float; serve --runner onnx)",
                        FastFIPStream(model, backend="onnxruntime")))
        runners.append(("ONNX Runtime int8 (the server's default)",
                        FastFIPStream(model, backend="onnxruntime-int8")))
    runners.append(("TransPose-style online (26-frame window)", peer.make_stream()))
    rounds = max(1, min(rounds, frames))
    times = {(name, b): ([], []) for name, _ in runners for b in performers}
    for k in range(rounds):
        n = frames // rounds + (1 if k < frames % rounds else 0)
        for b in performers:
            for name, stream in runners:
                wall, cpu = time_steps(stream, b, n, warmup, seed + k)
                times[name, b][0].extend(wall)
                times[name, b][1].extend(cpu)
    results = []
    for name, _ in runners:
        for b in performers:
            r = {"runner": name, "performers": b, **_summary(*times[name, b])}
            r["per_performer_ms"] = r["median_ms"] / b
            results.append(r)
    eager = {r["performers"]: r["median_ms"] for r in results if r["runner"].startswith("FIPStream")}
    for r in results:
        r["speedup_vs_eager"] = eager[r["performers"]] / r["median_ms"]
        if r["performers"] in TARGETS_MS and not r["runner"].startswith("TransPose"):
            r["target_ms"] = TARGETS_MS[r["performers"]]
            r["meets_target"] = r["median_ms"] <= TARGETS_MS[r["performers"]]
    out = {"machine": machine(), "threads": 1, "weights": source, "frames": frames,
           "warmup": warmup, "rounds": rounds, "results": results}
    out["text"] = _table(out)
    return out


def _table(out: dict) -> str:
    m = out["machine"]
    lines = [f"machine: {m['cpu']}, {m['cores']} cores, torch {m['torch']}"
             + (f", onnxruntime {m['onnxruntime']}" if "onnxruntime" in m else ", onnxruntime not installed")
             + (f", load {m['load_average_1m']:.1f}" if "load_average_1m" in m else ""),
             f"one thread; {out['weights']}; wall time of one streaming step (ms)", "",
             f"{'runner':<48} {'perf':>4} {'median':>8} {'p99':>8} {'cpu':>7} {'/perf':>7} {'x eager':>7}  target"]
    for r in out["results"]:
        tgt = ""
        if "target_ms" in r:
            tgt = f"<= {r['target_ms']:g}: {'yes' if r['meets_target'] else 'NO'}"
        lines.append(f"{r['runner']:<48} {r['performers']:>4} {r['median_ms']:>8.3f} {r['p99_ms']:>8.3f} "
                     f"{r['cpu_median_ms']:>7.3f} {r['per_performer_ms']:>7.3f} {r['speedup_vs_eager']:>7.2f}  {tgt}")
    lines += ["", "median/p99: wall time; cpu: this thread's CPU time (median); /perf: median per "
              "performer; target: issue 3 (median, one core)"]
    return "\n".join(lines)
