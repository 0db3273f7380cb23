"""The server's frame as ONE ONNX Runtime call: calibration, normalisation, the FIP step,
world rotations, forward kinematics, quaternions and the finite/unit check, fused.

Why: for one performer the numpy stages around the model are ~60 small calls, each a few
microseconds, and after the 16 ms between frames every one of them runs cold. In one graph
they cost a few microseconds in all (``bench server``'s stages show the difference: with
this runner "calibration", "normalisation" and "fk" are inside "model").

The graph is the same torch formulas the rest of the package uses (``body.rotations``,
``imu.normalization``, ``model.fast.step_core``), traced once; the numpy twins in
``engine.py`` remain for the runners that are not ONNX (eager, fast, the TransPose peer).

Inputs (``B`` performers): ``ori_q (B, 6, 4)`` and ``acc (B, 6, 3)`` as the sensors gave
them; the calibration terms ``world2body (B, 1, 3, 3)``, ``sensor2bone (B, 6, 3, 3)``,
``acc_offset (B, 6, 3)``; the bone ``offsets (B, 24, 3)``; the step graph's states and
context (``model.onnx_export``). Outputs: ``local_quats``, ``global_quats (B, 24, 4)``,
``positions (B, 24, 3)`` relative to the root (the caller adds it: translation runs after),
``root_ori (B, 3, 3)``, the calibrated ``acc_world (B, 6, 3)``, ``joint_positions (B, 19, 3)``,
``good (B,)`` and the new states.
"""

from __future__ import annotations

import io

import numpy as np
import torch
from torch import Tensor, nn

from ..body import rotations as R
from ..body.joints import PARENTS, WORLD_SOURCE
from ..body.kinematics import bone_chains
from ..imu.normalization import normalize_unchecked
from ..model.fast import prepare, step_core
from ..model.fip import FIP
from ..model.onnx_export import INPUTS as STEP_INPUTS
from ..model.onnx_export import (OnnxFIPStream, example_inputs, int8_shapes, pack_state, quantize_int8,
                                 trace, unpack_context, unpack_state)

FRAME_INPUTS = ("ori_q", "acc", "world2body", "sensor2bone", "acc_offset", "offsets") + STEP_INPUTS[1:]
FRAME_OUTPUTS = ("local_quats", "global_quats", "positions", "root_ori", "acc_world", "joint_positions",
                 "good", "new_state_integral", "new_state_upper", "new_state_lower")


class FrameGraph(nn.Module):
    """What is exported: raw samples and calibration terms -> quaternions and positions."""

    def __init__(self, w):
        super().__init__()
        self.w = w
        self.src = torch.as_tensor(WORLD_SOURCE[1:])
        par, chain = bone_chains(tuple(PARENTS))
        self.par, self.chain = torch.as_tensor(par), torch.as_tensor(chain)

    def forward(self, ori_q, acc, world2body, sensor2bone, acc_offset, offsets,
                state_integral, state_upper, state_lower, context):
        w = self.w
        # calibration (Calibration.apply): W R S, W a - o
        ori = world2body @ R.quat_to_matrix(ori_q) @ sensor2bone
        acc = (acc[..., None, :] @ world2body.transpose(-1, -2))[..., 0, :] - acc_offset
        x, root_ori = normalize_unchecked(ori, acc)
        # never let a non-finite input into the LSTM state (checked samples cannot carry one);
        # s - s is 0 exactly when the sum is finite: three nodes where isfinite().all() is ten
        s = x.sum((1, 2), keepdim=True)
        ok = (s - s) == 0
        x = torch.where(ok, x, 0.0)
        root_ori = torch.where(ok, root_ori, torch.eye(3))
        state = unpack_state(w, state_integral, state_upper, state_lower)
        _, joints, glob, loc, new = step_core(w, x, unpack_context(w, context), state)
        # world rotations R_root G (unestimated joints turn with their parent), positions
        world = torch.cat((root_ori[:, None], root_ori[:, None] @ glob[:, self.src]), 1)
        bones = (world[:, self.par] @ offsets[:, 1:, :, None])[..., 0]
        pos = self.chain @ bones
        local = torch.cat((root_ori[:, None], loc[:, 1:]), 1)
        q = R.matrix_to_quat(torch.stack((local, world)))
        # usable: unit quaternions (their summed error is small; NaN fails) and finite positions
        err = ((q * q).sum(-1) - 1.0).abs().sum((0, 2))
        p = pos.sum((1, 2))
        good = (err + (p - p)) < 1e-3
        s_int, s_up, s_low = pack_state(w, new)
        return q[0], q[1], pos, root_ori, acc, joints.reshape(-1, 19, 3), good, s_int, s_up, s_low


def export_frame_graph(model: FIP, w, opset: int = 17) -> bytes:
    """The fused frame graph of ``model`` (eval mode) as ONNX bytes, batch axis dynamic."""
    step = example_inputs(model, w)
    b = step["x"].shape[0]
    q = torch.zeros(b, 6, 4)
    q[..., 0] = 1.0
    eye = torch.eye(3)
    args = (q, torch.zeros(b, 6, 3), eye.expand(b, 1, 3, 3).contiguous(), eye.expand(b, 6, 3, 3).contiguous(),
            torch.zeros(b, 6, 3), torch.zeros(b, 24, 3), *(step[k] for k in STEP_INPUTS[1:]))
    buf = io.BytesIO()
    trace(FrameGraph(w), args, buf, FRAME_INPUTS, FRAME_OUTPUTS, opset)
    return buf.getvalue()


class FusedFrameRunner:
    """The engine's runner for the ``onnx`` and ``onnx-int8`` runners: ``reset`` and
    ``reset_rows`` as every runner has, and ``step_frame`` in place of ``step``."""

    delay = 0

    def __init__(self, model: FIP, int8: bool = True, threads: int = 1, wide_threads: int = 1):
        if not isinstance(model, FIP):
            raise TypeError(f"the fused frame runs FIP models, not {type(model).__name__}")
        w = prepare(model)
        graph = export_frame_graph(model, w)
        if int8:
            graph = quantize_int8(graph, int8_shapes(w))
        self._ort = OnnxFIPStream(model, graph, threads=threads, weights=w, wide_threads=wide_threads)

    def reset(self, measurements: Tensor, initial_pose: Tensor) -> dict[str, Tensor]:
        out = self._ort.reset(measurements, initial_pose)
        # ``warm``'s inputs: one performer at rest, with row 0's context and zero states
        eye = np.eye(3, dtype=np.float32)
        self._scratch = {k: v[:1].copy() for k, v in self._ort.feeds.items()}
        self._scratch.update(ori_q=np.tile(np.float32([1, 0, 0, 0]), (1, 6, 1)),
                             acc=np.zeros((1, 6, 3), np.float32), world2body=eye[None, None].copy(),
                             sensor2bone=np.tile(eye, (1, 6, 1, 1)),
                             acc_offset=np.zeros((1, 6, 3), np.float32),
                             offsets=np.zeros((1, 24, 3), np.float32))
        return out

    def reset_rows(self, idx, measurements: Tensor, initial_pose: Tensor) -> None:
        self._ort.reset_rows(idx, measurements, initial_pose)

    def warm(self) -> None:
        """One throwaway run of the graph for one performer, to bring its weights back into
        the cache just before a frame is due (the server's ``keep_warm``). After the 16 ms
        between frames they are gone: one performer's frame took 0.85 ms, 0.36 ms back to
        back and 0.50 ms 0.5-2 ms after a warm run (docs/benchmarks.md). Nothing is kept, so no
        pose or state changes."""
        if self._ort.feeds is None:
            raise RuntimeError("FusedFrameRunner.warm before reset")
        self._ort.session.run(None, self._scratch)

    def step_frame(self, ori_q, acc, world2body, sensor2bone, acc_offset, offsets) -> dict[str, np.ndarray]:
        """One frame for every performer (float32 arrays, shapes in the module docstring)."""
        return self._ort.run({"ori_q": ori_q, "acc": acc, "world2body": world2body,
                              "sensor2bone": sensor2bone, "acc_offset": acc_offset, "offsets": offsets})


def load_stream(checkpoint: str = "default", runner: str = "auto", threads: int | str = "auto"):
    """A checkpoint path, or ``"default"`` (the shipped model) -> the engine's runner
    (``model.runners``: auto, onnx-int8, onnx, fast, eager); a FIP model on an ONNX runner
    runs the whole frame as one graph (``FusedFrameRunner``). ``threads``: the model step's
    threads, or ``"auto"``: one, and two from ``onnx_export.WIDE_ROWS`` performers on (fused runner)."""
    from ..model import load_checkpoint, resolve_checkpoint
    from ..model.runners import make_runner, resolve_runner, step_threads
    name = resolve_runner(runner)   # a bad name fails before the checkpoint loads
    n, wide = step_threads(threads)
    model, _, _ = load_checkpoint(resolve_checkpoint(checkpoint))
    if isinstance(model, FIP) and name in ("onnx", "onnx-int8"):
        return FusedFrameRunner(model.eval(), int8=name == "onnx-int8", threads=n, wide_threads=wide)
    return make_runner(model.eval(), runner, n)
