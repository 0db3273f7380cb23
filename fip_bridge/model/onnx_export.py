"""The FIP streaming step as an ONNX graph, and a runner for it on ONNX Runtime.

The graph is ``fast.step_core`` traced once (one implementation for eager and ONNX), with
a dynamic batch axis. It holds no state: the caller feeds the LSTM states back in.

Inputs (``B`` performers; ``R`` = 5 integral rows per performer, 1 for the no-shared
ablation; ``H`` hidden sizes)::

    x              (B, 5, 12)    one frame, ``fip_bridge.imu.normalization`` layout
    state_integral (B, R, 4 H)   per LSTM layer [h, c], layers side by side
    state_upper    (B, 4 H)
    state_lower    (B, 4 H)
    context        (B, C)        per-performer constants (``OnnxFIPStream.reset`` makes
                                 them: ``pack_context(fast.context(...))``, C = 2063)

Outputs: ``leaf_positions (B, 5, 3)``, ``joint_positions (B, 19, 3)``, ``global_rotations
(B, 15, 3, 3)``, ``local_rotations (B, 24, 3, 3)`` and the three new states (same names
with ``new_``). ``context`` is computed once per performer at reset from the body
measurements and the calibration pose (``FIP.encode`` plus the folded biases), so a consumer
outside Python needs it from a Python reset; the states start at zero.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from .fast import BACKENDS, FastFIPStream, context, prepare, step_core, zero_state
from .fip import FIP

INPUTS = ("x", "state_integral", "state_upper", "state_lower", "context")
OUTPUTS = ("leaf_positions", "joint_positions", "global_rotations", "local_rotations",
           "new_state_integral", "new_state_upper", "new_state_lower")


# Reshapes in what is traced leave the batch to -1 and name every other size: a reshape by
# ``x.shape[0]`` exports as Shape -> Gather -> Unsqueeze -> Concat, four nodes that run per frame.

def pack_state(w, state: list[Tensor]) -> list[Tensor]:
    """``fast`` state list -> the three graph state tensors."""
    n_int = 2 * len(w.int_lstm)
    n_up = 2 * len(w.half_lstm[0])
    integ = torch.cat(state[:n_int], -1).reshape(-1, w.rows, n_int * w.int_h)
    return [integ, torch.cat(state[n_int:n_int + n_up], -1), torch.cat(state[n_int + n_up:], -1)]


def unpack_state(w, integ: Tensor, up: Tensor, low: Tensor) -> list[Tensor]:
    integ = integ.reshape(-1, 2 * len(w.int_lstm) * w.int_h)
    out = list(integ.split(w.int_h, -1))
    out += list(up.split(w.half_h[0], -1))
    out += list(low.split(w.half_h[1], -1))
    return out


def pack_context(ctx: list[Tensor]) -> Tensor:
    b = ctx[1].shape[0]
    return torch.cat([c.reshape(b, -1) for c in ctx], -1)


def unpack_context(w, vec: Tensor) -> list[Tensor]:
    sizes = [3 * 5, 4 * w.half_h[0], 4 * w.half_h[1], sum(w.ik_hidden), sum(w.emb_n)]
    leaf, up, low, ik, emb = vec.split(sizes, -1)
    return [leaf.reshape(-1, 15 // w.rows), up, low, ik, emb]


class StepGraph(nn.Module):
    """What is exported: packed inputs -> ``step_core`` -> packed outputs."""

    def __init__(self, w):
        super().__init__()
        self.w = w

    def forward(self, x, state_integral, state_upper, state_lower, ctx):
        w = self.w
        state = unpack_state(w, state_integral, state_upper, state_lower)
        leaves, joints, glob, loc, new = step_core(w, x, unpack_context(w, ctx), state)
        s_int, s_up, s_low = pack_state(w, new)
        return (leaves.reshape(-1, 5, 3), joints.reshape(-1, 19, 3), glob, loc, s_int, s_up, s_low)


def graph_inputs(stream: FastFIPStream, x: Tensor) -> dict[str, np.ndarray]:
    """The graph's feeds for the stream's current state and one frame."""
    vals = [x, *pack_state(stream.w, stream.state), pack_context(stream.ctx)]
    return {k: v.detach().float().contiguous().numpy() for k, v in zip(INPUTS, vals)}


def example_inputs(model: FIP, w, batch: int = 2) -> dict[str, Tensor]:
    """The step graph's inputs for ``batch`` performers just reset (zero states, a T-pose
    context), to trace a graph with."""
    ctx, _ = context(w, model, torch.tensor([[0.0, 1.7, 0.6, 0.8]] * batch),
                     torch.eye(3).expand(batch, 15, 3, 3))
    vals = [torch.zeros(batch, 5, 12), *pack_state(w, zero_state(w, batch)), pack_context(ctx)]
    return dict(zip(INPUTS, vals))


def trace(module: nn.Module, args: tuple, target, inputs, outputs, opset: int = 17) -> None:
    """``module`` traced to ONNX at ``target`` (a file name or a binary file object), every
    input and output with a dynamic batch axis. Uses torch's TorchScript-based exporter,
    which needs no extra package."""
    dyn = {k: {0: "batch"} for k in (*inputs, *outputs)}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # the TorchScript exporter's deprecation notice
        torch.onnx.export(module, args, target, input_names=list(inputs), output_names=list(outputs),
                          dynamic_axes=dyn, opset_version=opset, dynamo=False, do_constant_folding=True)


def export(model: FIP, path, opset: int = 17):
    """Write the step graph of ``model`` (eval mode) to ``path`` (a file name or a binary
    file object)."""
    path = Path(path) if isinstance(path, (str, Path)) else path
    w = FastFIPStream(model, backend="torch").w   # (its checks: a FIP model in eval mode)
    args = tuple(example_inputs(model, w).values())
    trace(StepGraph(w), args, str(path) if isinstance(path, Path) else path, INPUTS, OUTPUTS, opset)
    return path


WIDE_ROWS = 16   # performers from which a step may use several threads (README, "Measured")


def _session(src: str | bytes, threads: int):
    import onnxruntime as ort      # a run-time option, imported only when used
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(src, opts, providers=["CPUExecutionProvider"])


class OnnxFIPStream:
    """``FIPStream``'s interface on ONNX Runtime: ``reset`` computes the per-performer
    context with torch (``FIP.encode``), each ``step`` is one ``session.run``."""

    delay = 0

    def __init__(self, model: FIP, path: str | Path | bytes, threads: int = 1, weights=None,
                 wide_threads: int = 1):
        src = path if isinstance(path, bytes) else str(path)
        self.session = _session(src, threads)
        # From WIDE_ROWS performers a step runs on ``wide_threads`` threads; below that a
        # second thread costs more in hand-over than it saves. The outputs are bit-equal
        # across thread counts (tested), so the choice never changes a replay.
        self._wide = _session(src, wide_threads) if wide_threads > threads else self.session
        self._outputs = [o.name for o in self.session.get_outputs()]
        self.model, self.w = model, prepare(model) if weights is None else weights
        self.feeds: dict[str, np.ndarray] | None = None

    def reset(self, measurements: Tensor, initial_pose: Tensor) -> dict[str, Tensor]:
        ctx, enc = context(self.w, self.model, measurements.float(), initial_pose.float())
        b = measurements.shape[0]
        state = pack_state(self.w, zero_state(self.w, b))
        self.feeds = {"context": pack_context(ctx).numpy()}
        self.feeds.update({k: v.numpy() for k, v in zip(INPUTS[1:4], state)})
        return {"skeleton": enc["skeleton"], "initial_leaves": enc["initial_leaves"]}

    def reset_rows(self, idx, measurements: Tensor, initial_pose: Tensor) -> None:
        """Restart performers ``idx`` only (new context, zero states); the others run on."""
        if self.feeds is None:
            raise RuntimeError("OnnxFIPStream.reset_rows before reset")
        sel = np.asarray(idx, dtype=np.int64)
        ctx, _ = context(self.w, self.model, measurements.float(), initial_pose.float())
        self.feeds["context"][sel] = pack_context(ctx).numpy()
        for k in INPUTS[1:4]:
            self.feeds[k] = self.feeds[k].copy()  # ONNX Runtime's outputs may be read-only
            self.feeds[k][sel] = 0.0

    def step(self, x: Tensor) -> dict[str, Tensor]:
        if self.feeds is None:
            raise RuntimeError("OnnxFIPStream.step before reset")
        b = self.feeds["context"].shape[0]
        if tuple(x.shape) != (b, 5, 12):
            raise ValueError(f"expected x ({b}, 5, 12), got {tuple(x.shape)}")
        out = self.run({"x": np.ascontiguousarray(x.numpy(), dtype=np.float32)})
        return {k: torch.from_numpy(out[k]) for k in OUTPUTS[:4]}

    def run(self, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """One ``session.run`` on the kept states and contexts plus ``feeds``: the new states
        are kept, every output is returned by name. Any graph with this state contract runs
        here (the server's fused frame graph too)."""
        if self.feeds is None:
            raise RuntimeError("OnnxFIPStream.run before reset")
        self.feeds.update(feeds)
        session = self._wide if self.feeds["context"].shape[0] >= WIDE_ROWS else self.session
        out = dict(zip(self._outputs, session.run(None, self.feeds)))
        for k in INPUTS[1:4]:
            self.feeds[k] = out["new_" + k]
        return out


def quantize_int8(graph: bytes, shapes: set[tuple[int, ...]]) -> bytes:
    """The step graph with the matrix products whose weights have one of ``shapes`` in
    int8 (ONNX Runtime's dynamic quantization: per-output-channel weight scales,
    activations quantized per call). ``_ort_stream`` passes :func:`int8_shapes`. Without
    VNNI, x86 int8 kernels can saturate, so the weights then keep 7 bits (``reduce_range``),
    as ONNX Runtime's documentation advises."""
    import logging
    import tempfile

    import onnx
    from onnx import numpy_helper
    from onnxruntime.quantization import QuantType, quantize_dynamic
    model = onnx.load_from_string(graph)
    nodes = []
    for n in model.graph.node:   # the tracer bakes weights in as Constant nodes, and the
        t = n.attribute[0].t if n.op_type == "Constant" and n.attribute else None
        if t is not None and tuple(numpy_helper.to_array(t).shape) in shapes:
            t.name = n.output[0]  # quantizer rewrites only products of initializers
            model.graph.initializer.append(t)
        else:
            nodes.append(n)
    del model.graph.node[:]
    model.graph.node.extend(nodes)
    root = logging.getLogger()

    def hush(rec: logging.LogRecord) -> bool:
        """The quantizer logs to the root logger: its INFO lines (which products it skips)
        and its pre-processing advice (for image models) would print at every server start."""
        if "onnxruntime" in rec.pathname and rec.levelno < logging.WARNING:
            return False
        return "pre-processing before quantization" not in rec.getMessage()
    root.addFilter(hush)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "int8.onnx"
            quantize_dynamic(model, out, weight_type=QuantType.QInt8, per_channel=True,
                             reduce_range=not _int8_dot_product(),
                             op_types_to_quantize=["Gemm", "MatMul"])
            return out.read_bytes()
    finally:
        root.removeFilter(hush)


def int8_shapes(w) -> set[tuple[int, ...]]:
    """The weights the int8 runner quantizes: every LSTM layer's product, the shared integral
    regressor's two and the half-body regressors' four (1.32 M of a step's 1.5 M weights).
    They add no error and no jitter (model card). The IK and the decoders stay float: with
    them in int8 too the output jitters 18-59% more (the per-call activation scales change
    every frame, and those products feed the pose directly)."""
    lstms = list(w.int_lstm) + [layer for half in w.half_lstm for layer in half]
    return {tuple(wt.shape) for wt, _ in lstms}   # (in + H, 4H) per layer


def _int8_dot_product() -> bool:
    """Whether this CPU has int8 dot-product instructions (x86 VNNI; any ARM64)."""
    import platform
    if platform.machine().lower() in ("arm64", "aarch64"):
        return True
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return "avx512_vnni" in flags or "avx_vnni" in flags


def _ort_stream(model: FIP, w, threads: int, int8: bool = False) -> OnnxFIPStream:
    """``FastFIPStream``'s "onnxruntime" backends: export the step in memory (``int8``:
    quantized), open it."""
    import io
    buf = io.BytesIO()
    export(model, buf)
    graph = quantize_int8(buf.getvalue(), int8_shapes(w)) if int8 else buf.getvalue()
    return OnnxFIPStream(model, graph, threads=threads, weights=w)


BACKENDS["onnxruntime"] = _ort_stream
BACKENDS["onnxruntime-int8"] = lambda model, w, threads: _ort_stream(model, w, threads, int8=True)


def parity(model: FIP, path: str | Path, frames: int = 100, batch: int = 4, seed: int = 0) -> dict:
    """Max abs difference per output between ONNX Runtime and ``FIPStream`` over ``frames``
    frames of random input for ``batch`` performers."""
    from .bench import random_inputs  # lazily, like FIPStream: only the parity check needs them
    from .stream import FIPStream
    x, meas, pose = random_inputs(batch, frames, seed)
    ref, onnx = FIPStream(model), OnnxFIPStream(model, path)
    ref.reset(meas, pose)
    onnx.reset(meas, pose)
    err: dict[str, float] = {}
    with torch.inference_mode():
        for t in range(frames):
            a, b = ref.step(x[t]), onnx.step(x[t])
            for k in a:
                err[k] = max(err.get(k, 0.0), float((a[k] - b[k]).abs().max()))
    return {"frames": frames, "batch": batch, "max_abs_diff": err, "max": max(err.values())}
