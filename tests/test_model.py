"""The FIP network: shapes, size, streaming == sequence, checkpoints, rotations, gradients."""

from __future__ import annotations

import pickle

import pytest
import torch

from fip_bridge.body.joints import IGNORED_JOINTS
from fip_bridge.model import FIP, FIPStream, load_checkpoint, save_checkpoint
from fip_bridge.model.bench import random_inputs


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return FIP().eval()


def test_shapes(model):
    x, m, pose = random_inputs(2, 5, batch_first=True)
    with torch.no_grad():
        out = model(x, m, pose)
    expected = {"skeleton": (2, 57), "initial_leaves": (2, 5, 3),
                "leaf_positions": (2, 5, 5, 3), "joint_positions": (2, 5, 19, 3),
                "global_rotations": (2, 5, 15, 3, 3), "local_rotations": (2, 5, 24, 3, 3)}
    assert {k: tuple(v.shape) for k, v in out.items()} == expected
    assert all(torch.isfinite(v).all() for v in out.values())


@pytest.mark.parametrize("kwargs", [{"ik": "mlp"}, {"use_shape": False}])
def test_ablations_run(kwargs):
    x, m, pose = random_inputs(2, 3, batch_first=True)
    out = FIP(**kwargs).eval()(x, m, pose)
    assert out["local_rotations"].shape == (2, 3, 24, 3, 3)
    with pytest.raises(ValueError):
        FIP(ik="nope")


def test_no_shape_ignores_measurements():
    model = FIP(use_shape=False).eval()
    x, m, pose = random_inputs(2, 3, batch_first=True)
    a = model(x, m, pose)["joint_positions"]
    b = model(x, m * 1.3, pose)["joint_positions"]
    assert torch.equal(a, b)


def test_parameter_count(model):
    n = sum(p.numel() for p in model.parameters())
    print(f"FIP parameters: {n:,}")
    assert 2.4e6 < n < 3.6e6


def test_rotations_orthonormal(model):
    x, m, pose = random_inputs(2, 4, seed=1, batch_first=True)
    with torch.no_grad():
        out = model(x * 5, m, pose)
    for key in ("global_rotations", "local_rotations"):
        r = out[key].double()
        eye = torch.eye(3, dtype=r.dtype)
        assert (r.transpose(-1, -2) @ r - eye).abs().max() < 1e-5
        assert (torch.linalg.det(r) - 1).abs().max() < 1e-5
    local = out["local_rotations"]
    assert torch.equal(local[..., list(IGNORED_JOINTS) + [0], :, :],
                       torch.eye(3).expand(2, 4, 9, 3, 3))


def test_stream_equals_sequence(model):
    x, m, pose = random_inputs(3, 40, seed=2, batch_first=True)
    with torch.no_grad():
        seq = model(x, m, pose)
    stream = FIPStream(model)
    with torch.inference_mode():
        first = stream.reset(m, pose)
        steps = [stream.step(x[:, t]) for t in range(x.shape[1])]
    assert (first["skeleton"] - seq["skeleton"]).abs().max() < 1e-5
    for key, value in steps[0].items():
        got = torch.stack([s[key] for s in steps], dim=1)
        assert torch.isfinite(got).all()
        assert (got - seq[key]).abs().max() < 1e-5, key
    with pytest.raises(ValueError):
        stream.step(x[:2, 0])


def test_stream_extreme_inputs_finite(model):
    x, m, pose = random_inputs(1, 3, seed=3, batch_first=True)
    stream = FIPStream(model)
    stream.reset(m, pose)
    for big in (0.0, 1e4):
        out = stream.step(torch.full((1, 5, 12), big))
        assert all(torch.isfinite(v).all() for v in out.values())


def test_checkpoint_round_trip(model, tmp_path):
    path = tmp_path / "fip.pt"
    config = {"lr": 1e-3, "epochs": 2, "name": "test", "layers": [1, 2]}
    extra = {"step": 7, "stats": torch.arange(3.0), "note": None}
    save_checkpoint(path, model, config, extra)
    loaded, cfg, ext = load_checkpoint(path)
    assert cfg == config and ext["step"] == 7 and torch.equal(ext["stats"], torch.arange(3.0))
    assert not loaded.training
    x, m, pose = random_inputs(2, 6, seed=4, batch_first=True)
    with torch.no_grad():
        a, b = model(x, m, pose), loaded(x, m, pose)
    assert all(torch.equal(a[k], b[k]) for k in a)
    with pytest.raises(TypeError):
        save_checkpoint(tmp_path / "bad.pt", model, {"obj": object()}, {})


class Payload:
    """An arbitrary object: unpickling it would run code of the file's choosing."""

    def __reduce__(self):
        return (print, ("pickled code ran",))


def test_checkpoint_refuses_pickled_object(tmp_path):
    path = tmp_path / "evil.pt"
    torch.save({"format": "fip_bridge.fip/1", "payload": Payload()}, path)
    with pytest.raises(ValueError, match="refused"):
        load_checkpoint(path)
    path2 = tmp_path / "raw.pkl"
    path2.write_bytes(pickle.dumps(Payload(), protocol=2))
    with pytest.raises(ValueError):
        load_checkpoint(path2)


def test_gradients_reach_every_parameter():
    torch.manual_seed(1)
    model = FIP().train()
    x, m, pose = random_inputs(4, 6, seed=5, batch_first=True)
    out = model(x, m, pose)
    loss = out["joint_positions"].square().mean() + out["global_rotations"].sum() \
        + out["skeleton"].square().mean()
    loss.backward()
    missing = [n for n, p in model.named_parameters()
               if p.grad is None or not torch.isfinite(p.grad).all() or p.grad.abs().sum() == 0]
    assert not missing


def test_mlp_ik_ablation_matches_the_tree_solvers_size():
    from fip_bridge.model.fip import MLPIKSolver, TreeIKSolver
    tree = sum(p.numel() for p in TreeIKSolver().parameters())
    flat = sum(p.numel() for p in MLPIKSolver().parameters())
    assert abs(flat - tree) / tree < 0.01, (flat, tree)


def test_body_measurements_change_the_pose_through_the_concatenated_embedding():
    """The measurement embedding enters the half-body regressors' data embedding (paper):
    a different body changes the joints even with the skeleton held fixed."""
    torch.manual_seed(0)
    model = FIP().eval()
    assert model.upper.data_embedding[0].in_features == 3 * 12 + 128
    assert model.lower.data_embedding[0].in_features == 2 * 12 + 128
    x = torch.randn(1, 5, 5, 12)
    ctx = model.encode(torch.tensor([[0.0, 1.75, 0.55, 0.85]]), torch.eye(3).expand(1, 15, 3, 3))
    a, _ = model.frames(x, ctx)
    ctx2 = dict(ctx, code=model.tpose.body_code(torch.tensor([[1.0, 1.55, 0.48, 0.75]])))
    b, _ = model.frames(x, ctx2)
    assert (a["joint_positions"] - b["joint_positions"]).abs().max() > 1e-4
