"""FastFIPStream equals FIPStream (100 frames, batched, random weights), every config.

Default-initialised 6D outputs are tiny (|a| ~ 0.05), where Gram-Schmidt magnifies float
rounding ~20x (FIPStream batched vs one performer already differs by ~3e-6 there). A
trained network emits unit-length 6D columns, so the all-output 1e-5 checks give the IK
read-out biases the 6D of random rotations: still random weights, realistic conditioning.
"""

from __future__ import annotations

import pytest
import torch

from fip_bridge.body.rotations import axis_angle_to_matrix, matrix_to_r6d
from fip_bridge.model import FIP, FIPStream
from fip_bridge.model.bench import random_inputs
from fip_bridge.model.fast import FastFIPStream, onnxruntime_available
from fip_bridge.model.transpose import TransPose

FRAMES = 100


def conditioned_fip(seed=0, **kwargs) -> FIP:
    """Random weights; the IK read-outs biased towards unit 6D columns, as after training."""
    torch.manual_seed(seed)
    model = FIP(**kwargs).eval()
    g = torch.Generator().manual_seed(seed + 1)
    nets = list(model.ik.stages) if hasattr(model.ik, "stages") else [model.ik.net]
    with torch.no_grad():
        for net in nets:
            last = net[-1]
            n = last.out_features // 6
            last.bias.copy_(matrix_to_r6d(axis_angle_to_matrix(torch.randn(n, 3, generator=g))).flatten())
    return model


def _max_diff(model, fast, frames=FRAMES, b=4, seed=0):
    x, m, pose = random_inputs(b, frames, seed)
    ref = FIPStream(model)
    r0, f0 = ref.reset(m, pose), fast.reset(m, pose)
    assert torch.equal(r0["skeleton"], f0["skeleton"])
    err: dict[str, float] = {}
    with torch.inference_mode():
        for t in range(frames):
            a, f = ref.step(x[t]), fast.step(x[t])
            assert a.keys() == f.keys()
            for k in a:
                assert f[k].shape == a[k].shape and f[k].dtype == torch.float32
                assert torch.isfinite(f[k]).all()
                err[k] = max(err.get(k, 0.0), float((a[k] - f[k]).abs().max()))
    return err


@pytest.mark.slow
@pytest.mark.parametrize("kwargs", [{}, {"shape_fusion": "add"}, {"ik": "mlp"}, {"use_shape": False},
                                    {"shared_integral": False}])
def test_torch_backend_equals_fipstream(kwargs):
    model = conditioned_fip(**kwargs)
    err = _max_diff(model, FastFIPStream(model, backend="torch"))
    assert max(err.values()) < 1e-5, err


def test_default_init_positions_exact_rotations_close():
    torch.manual_seed(3)
    model = FIP().eval()
    err = _max_diff(model, FastFIPStream(model, backend="torch"), frames=60, b=3, seed=1)
    assert err["leaf_positions"] < 1e-6 and err["joint_positions"] < 1e-6, err
    assert err["global_rotations"] < 1e-4 and err["local_rotations"] < 1e-4, err


@pytest.mark.slow
@pytest.mark.skipif(not onnxruntime_available(), reason="onnxruntime not installed")
def test_onnxruntime_backend_equals_fipstream():
    model = conditioned_fip(seed=5)
    fast = FastFIPStream(model, backend="onnxruntime")
    assert fast.backend == "onnxruntime"
    err = _max_diff(model, fast)
    assert max(err.values()) < 1e-5, err


def test_reset_restarts_and_local_optional():
    model = conditioned_fip(seed=7)
    x, m, pose = random_inputs(2, 6, seed=2)
    fast = FastFIPStream(model, backend="torch")
    fast.reset(m, pose)
    first = [fast.step(x[t]) for t in range(6)]
    fast.reset(m, pose)                              # a second reset forgets the states
    again = [fast.step(x[t]) for t in range(6)]
    assert all(torch.equal(a[k], b[k]) for a, b in zip(first, again) for k in a)
    bare = FastFIPStream(model, backend="torch", local_rotations=False)
    bare.reset(m, pose)
    out = bare.step(x[0])
    assert "local_rotations" not in out
    assert torch.equal(out["global_rotations"], first[0]["global_rotations"])


def test_errors():
    model = conditioned_fip()
    fast = FastFIPStream(model, backend="torch")
    with pytest.raises(RuntimeError):
        fast.step(torch.zeros(1, 5, 12))
    _, m, pose = random_inputs(2, 1)
    fast.reset(m, pose)
    with pytest.raises(ValueError):
        fast.step(torch.zeros(3, 5, 12))
    with pytest.raises(ValueError):
        fast.step(torch.zeros(2, 6, 12))
    with pytest.raises(ValueError):
        FastFIPStream(FIP())                          # training mode: dropout would differ
    with pytest.raises(TypeError):
        FastFIPStream(TransPose().eval())
    with pytest.raises(ValueError):
        FastFIPStream(model, backend="tvm")


def test_extreme_inputs_stay_finite():
    model = conditioned_fip()
    fast = FastFIPStream(model, backend="torch")
    _, m, pose = random_inputs(1, 1)
    fast.reset(m, pose)
    for big in (0.0, 1e4, -1e4):
        out = fast.step(torch.full((1, 5, 12), big))
        assert all(torch.isfinite(v).all() for v in out.values())
