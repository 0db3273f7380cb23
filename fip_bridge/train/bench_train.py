"""``fip-bridge bench train``: the wall time of one training step (forward, loss, backward,
Adam) in float32 and under bfloat16 autocast (``--amp``), and with ``torch_compile=True``
the same two through ``torch.compile`` (its compile time reported apart, not in the step).
Timed in interleaved rounds so a burst of load falls on all alike; random inputs of the real
shapes (the speed does not depend on the values). On CPUs with AMX the bf16 step is ~2.3x
faster (model card)."""

from __future__ import annotations

import statistics
import time

import torch

from ..model import FIP
from ..model.bench import machine, random_inputs
from .train import losses


def _batch(batch: int, window: int) -> dict[str, torch.Tensor]:
    x, meas, pose = random_inputs(batch, window, batch_first=True)
    g = torch.Generator().manual_seed(1)
    return {"x": x, "measurements": meas, "initial_pose": pose,
            "pos": 0.3 * torch.randn(batch, window, 19, 3, generator=g),
            "rot": torch.eye(3).flatten().expand(batch, window, 15, 9).clone(),
            "skeleton": 0.1 * torch.randn(batch, 57, generator=g),
            "mask": torch.ones(batch, window, dtype=torch.bool)}


def run_train_bench(batch: int = 6, window: int = 1200, rounds: int = 3, threads: int = 1,
                    device: str = "cpu", torch_compile: bool = False) -> dict:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    dev = torch.device(device)
    model = FIP().to(dev).train()
    opt = torch.optim.Adam(model.parameters(), 1e-4)
    data = {k: v.to(dev) for k, v in _batch(batch, window).items()}

    forward = {False: model}
    if torch_compile:
        forward[True] = torch.compile(model, dynamic=False)   # dynamic shapes fail in Inductor here

    def step(amp: bool, compiled: bool = False) -> float:
        t0 = time.perf_counter()
        with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=amp):
            out = forward[compiled](data["x"], data["measurements"], data["initial_pose"])
        loss = losses({k: v.float() for k, v in out.items()}, data, 10.0)["total"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if dev.type == "cuda":
            torch.cuda.synchronize()
        return time.perf_counter() - t0

    variants = {"float32": (False, False), "bfloat16": (True, False)}
    compile_s = {}
    if torch_compile:
        variants.update({"float32 compiled": (False, True), "bfloat16 compiled": (True, True)})
    for name, v in variants.items():   # warm-up: allocator, kernels, autocast caches, compiling
        t0 = time.perf_counter()
        step(*v)
        if v[1]:
            compile_s[name] = round(time.perf_counter() - t0, 1)
    times: dict[str, list[float]] = {k: [] for k in variants}
    for _ in range(rounds):
        for name, v in variants.items():
            times[name].append(step(*v))
    med = {k: statistics.median(v) for k, v in times.items()}
    r = {"machine": dict(machine(), torch_threads=threads), "batch": batch, "window": window,
         "rounds": rounds, "step_s": {k: [round(t, 3) for t in v] for k, v in times.items()},
         "median_s": {k: round(v, 3) for k, v in med.items()},
         "speedup_bf16": round(med["float32"] / med["bfloat16"], 2)}
    if torch_compile:
        r["compile_s"] = compile_s
        r["speedup_compiled"] = {k: round(med[k.replace(" compiled", "")] / med[k], 2)
                                 for k in compile_s}
    return r


def text(r: dict) -> str:
    m = r["machine"]
    return (f"training step, batch {r['batch']} x {r['window']} frames, {m['torch_threads']} "
            f"thread(s), {m['cpu']}: float32 median {r['median_s']['float32']} s, bfloat16 "
            f"autocast {r['median_s']['bfloat16']} s ({r['speedup_bf16']}x), {r['rounds']} "
            f"interleaved rounds" + "".join(
                f"; {k} {r['median_s'][k]} s ({x}x, compiled in {r['compile_s'][k]} s)"
                for k, x in r.get("speedup_compiled", {}).items()))
