"""``reset_rows``: every streaming runner restarts chosen performers alone, and a restarted
row then equals a fresh one-performer stream of that performer (the server's per-performer
restarts rely on it; the engine calls nothing else)."""

from __future__ import annotations

import pytest
import torch

from fip_bridge.model import FIP, FIPStream
from fip_bridge.model.bench import random_inputs
from fip_bridge.model.fast import FastFIPStream, onnxruntime_available
from fip_bridge.model.transpose import TransPose



def _fip():
    torch.manual_seed(0)
    return FIP().eval()


def _runner(name):
    if name == "eager":
        return lambda: FIPStream(_fip())
    if name == "fast":
        return lambda: FastFIPStream(_fip(), backend="torch")
    if name == "onnx":
        if not onnxruntime_available():
            pytest.skip("onnxruntime not installed")
        m = _fip()
        s = FastFIPStream(m, backend="onnxruntime")
        return lambda: s
    torch.manual_seed(0)
    peer = TransPose(past=4, future=2).eval()
    return peer.make_stream


@pytest.mark.parametrize("name", ["eager", "fast", pytest.param("onnx", marks=pytest.mark.slow),
                                  "transpose"])
def test_restarted_row_equals_a_fresh_stream(name):
    make = _runner(name)
    x, meas, pose = random_inputs(3, 30, seed=4)
    root = torch.randn(30, 3, 12, generator=torch.Generator().manual_seed(5))

    def step(stream, t, rows=slice(None)):   # the peer reads the root sensor too
        if getattr(stream, "wants_root", False):
            return stream.step(x[t, rows], root[t, rows])
        return stream.step(x[t, rows])

    many = make()
    many.reset(meas, pose)
    with torch.inference_mode():
        for t in range(12):
            step(many, t)
    # performer 1 restarts with another body and pose; 0 and 2 run on
    meas2 = meas.clone()
    meas2[1] = torch.tensor([1.0, 1.62, 0.55, 0.78])
    many.reset_rows([1], meas2[1:2], pose[2:3])
    rows = []
    with torch.inference_mode():
        for t in range(12, 30):
            rows.append({k: v.clone() for k, v in step(many, t).items()})
    alone = make() if name != "onnx" else FastFIPStream(_fip(), backend="onnxruntime")
    alone.reset(meas2[1:2], pose[2:3])
    ref = make() if name != "onnx" else FastFIPStream(_fip(), backend="onnxruntime")
    ref.reset(meas, pose)
    with torch.inference_mode():
        for t in range(12):
            step(ref, t)
        for t, got in zip(range(12, 30), rows):
            a = step(alone, t, slice(1, 2))
            r = step(ref, t)
            for k in a:
                assert torch.allclose(got[k][1:2], a[k], atol=1e-4), (k, t)
                # untouched rows: what they would have been without the restart (the peer
                # runs them as a smaller batch for a while: float rounding only)
                assert torch.allclose(got[k][[0, 2]], r[k][[0, 2]], atol=1e-6), (k, t)
