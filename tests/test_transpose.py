"""The TransPose-style peer: FIP's training contract plus the root sensor, online window
semantics, checkpoints (old ones, without the root sensor, still load and run)."""

from __future__ import annotations

import pytest
import torch

from fip_bridge.body.joints import IGNORED_JOINTS
from fip_bridge.model import ARCHITECTURES, load_checkpoint, make_stream, save_checkpoint
from fip_bridge.model.bench import random_inputs
from fip_bridge.model.transpose import TransPose, imu_vector



def roots(b: int, t: int, seed: int = 0) -> torch.Tensor:
    """A root sensor per frame: acceleration in its frame, then a random rotation."""
    g = torch.Generator().manual_seed(seed)
    from fip_bridge.body.rotations import axis_angle_to_matrix
    return torch.cat((0.3 * torch.randn(b, t, 3, generator=g),
                      axis_angle_to_matrix(torch.randn(b, t, 3, generator=g)).flatten(-2)), -1)


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return TransPose().eval()


def test_registered_and_sizes(model):
    assert ARCHITECTURES["transpose"] is TransPose
    assert model.config == {"hidden": [256, 64, 128], "dropout": 0.2, "past": 20, "future": 5,
                            "leaf_noise": 0.04, "joint_noise": 0.025, "root_sensor": True}
    # the published stage widths: 72 -> 15, 87 -> 57, 129 -> 90 around biLSTMs 256/64/128
    assert model.pose_s1.embed.in_features == 72 and model.pose_s1.out.in_features == 512
    assert model.pose_s2.embed.in_features == 87 and model.pose_s2.lstm.hidden_size == 64
    assert model.pose_s3.embed.in_features == 57 + 72 and model.pose_s3.out.out_features == 90
    assert model.pose_s1.lstm.bidirectional and model.pose_s1.lstm.num_layers == 2


def test_imu_vector_layout():
    x = torch.arange(2 * 3 * 5 * 12, dtype=torch.float32).reshape(2, 3, 5, 12)
    v = imu_vector(x)
    assert v.shape == (2, 3, 72)
    assert torch.equal(v[..., 3:6], x[..., 1, :3])          # accelerations, sensor-major
    assert torch.equal(v[..., 15:18], torch.zeros(2, 3, 3))  # root acceleration
    assert torch.equal(v[..., 18 + 9:18 + 18], x[..., 1, 3:])
    assert torch.equal(v[..., 63:], torch.eye(3).flatten().expand(2, 3, 9))
    r = roots(2, 3)
    v = imu_vector(x, r)                                      # the root sensor in its slots
    assert torch.equal(v[..., 15:18], r[..., :3]) and torch.equal(v[..., 63:], r[..., 3:])
    assert torch.equal(v[..., :15], x[..., :3].flatten(-2))


def test_root_sensor_is_what_transpose_feeds():
    """Acceleration in the root's own frame (scaled as FIP's), rotation in the world."""
    from fip_bridge.body.joints import ROOT_SENSOR
    from fip_bridge.body.rotations import axis_angle_to_matrix
    from fip_bridge.imu.normalization import ACC_SCALE, root_sensor
    g = torch.Generator().manual_seed(5)
    ori = axis_angle_to_matrix(torch.randn(4, 6, 3, generator=g))
    acc = torch.randn(4, 6, 3, generator=g)
    r = root_sensor(ori, acc)
    root = ori[:, ROOT_SENSOR]
    assert torch.allclose(root @ r[:, :3, None] * ACC_SCALE, acc[:, ROOT_SENSOR, :, None], atol=1e-5)
    assert torch.equal(r[:, 3:], root.flatten(-2))


def test_forward_contract(model):
    x, m, pose = random_inputs(2, 7, batch_first=True)
    r = roots(2, 7)
    with torch.no_grad():
        out = model(x, m, pose, root=r)
        again = model(x, m * 1.2, pose.flip(1), root=r)   # shape and initial pose are not inputs
        other = model(x, m, pose, root=roots(2, 7, seed=1))
    assert (other["joint_positions"] - out["joint_positions"]).abs().max() > 1e-4  # it reads the root
    shapes = {k: tuple(v.shape) for k, v in out.items()}
    assert shapes == {"leaf_positions": (2, 7, 5, 3), "joint_positions": (2, 7, 19, 3),
                      "global_rotations": (2, 7, 15, 3, 3), "local_rotations": (2, 7, 24, 3, 3)}
    assert all(torch.equal(out[k], again[k]) for k in out)
    r = out["global_rotations"].double()
    assert (r.transpose(-1, -2) @ r - torch.eye(3, dtype=r.dtype)).abs().max() < 1e-5
    local = out["local_rotations"]
    assert torch.equal(local[..., list(IGNORED_JOINTS) + [0], :, :], torch.eye(3).expand(2, 7, 9, 3, 3))
    with pytest.raises(ValueError):
        model(x[..., :4, :], root=r)
    with pytest.raises(ValueError, match="root sensor"):
        model(x)


def test_training_noise_only_in_train_mode():
    torch.manual_seed(1)
    net = TransPose(dropout=0.0)
    x, _, _ = random_inputs(1, 4, batch_first=True)
    r = roots(1, 4)
    run = lambda key: net(x, root=r)[key]
    net.train()
    assert not torch.equal(run("joint_positions"), run("joint_positions"))  # noisy leaves
    assert torch.equal(run("leaf_positions"), run("leaf_positions"))        # S1 sees clean IMUs
    net.eval()
    assert torch.equal(run("joint_positions"), run("joint_positions"))


@pytest.mark.slow
def test_stream_equals_window_forward(model):
    """Step k runs the network over frames k-25..k, the frames before 0 being copies of
    frame 0 (the original's padding), and reports the window's frame 20, i.e. frame k-5."""
    x, m, pose = random_inputs(2, 34, seed=2, batch_first=True)
    r = roots(2, 34)
    stream = make_stream(model)
    assert stream.delay == 5
    stream.reset(m, pose)
    pad = lambda a: torch.cat((a[:, :1].expand(-1, 25, *a.shape[2:]), a), 1)   # 25 copies before
    xp, rp = pad(x), pad(r)
    for k in range(x.shape[1]):
        got = stream.step(x[:, k], r[:, k])
        with torch.no_grad():
            ref = model(xp[:, k:k + 26], root=rp[:, k:k + 26])
        for key, value in got.items():
            assert value.shape == ref[key][:, 0].shape
            assert (value - ref[key][:, 20]).abs().max() < 1e-5, (k, key)


@pytest.mark.slow
def test_stream_delay_semantics(model):
    """Step k reports frame k-5 and already sees frame k (the future of what it reports);
    frames older than the window no longer matter."""
    x, m, pose = random_inputs(1, 40, seed=3, batch_first=True)
    r = roots(1, 80)
    y = x.clone()
    y[:, 30] += 1.0                               # perturb frame 30 only
    outs = {}
    for name, seq in (("x", x), ("y", y)):
        s = make_stream(model)
        s.reset(m, pose)
        outs[name] = [s.step(seq[:, k], r[:, k])["joint_positions"] for k in range(seq.shape[1])]
    diff = [(a - b).abs().max().item() for a, b in zip(outs["x"], outs["y"])]
    assert max(diff[:30]) == 0.0                  # nothing before frame 30 arrives changes
    assert diff[30] > 1e-4                        # step 30 (pose of frame 25) sees frame 30
    assert max(diff[30:]) > 1e-3
    # step 35 reports frame 30 itself; at step 56 frame 30 would leave the window (t=40 here,
    # so check the window bound with a longer sequence below)
    z = torch.cat((x, x), dim=1)
    w = z.clone()
    w[:, 2] += 1.0
    s1, s2 = make_stream(model), make_stream(model)
    s1.reset(m, pose), s2.reset(m, pose)
    last = [(s1.step(z[:, k], r[:, k])["joint_positions"] - s2.step(w[:, k], r[:, k])["joint_positions"]).abs().max()
            for k in range(z.shape[1])]
    assert last[27] > 0 and max(last[28:]) == 0.0  # frame 2 is in windows up to step 27


def test_stream_errors(model):
    s = make_stream(model)
    with pytest.raises(RuntimeError):
        s.step(torch.zeros(1, 5, 12))
    x, m, pose = random_inputs(2, 1, batch_first=True)
    s.reset(m, pose)
    with pytest.raises(ValueError):
        s.step(torch.zeros(3, 5, 12), torch.zeros(3, 12))
    with pytest.raises(ValueError, match="root sensor"):
        s.step(torch.zeros(2, 5, 12))
    with pytest.raises(ValueError):
        s.step(torch.zeros(2, 5, 12), torch.zeros(2, 9))


def test_checkpoint_round_trip(model, tmp_path):
    path = tmp_path / "transpose.pt"
    save_checkpoint(path, model, {"epochs": 1}, {"step": 3})
    loaded, cfg, extra = load_checkpoint(path)
    assert isinstance(loaded, TransPose) and not loaded.training
    assert cfg == {"epochs": 1} and extra == {"step": 3} and loaded.config == model.config
    blob = torch.load(path, weights_only=True)
    assert blob["arch"] == "transpose"
    x, m, pose = random_inputs(2, 5, seed=4, batch_first=True)
    r = roots(2, 5)
    with torch.no_grad():
        a, b = model(x, m, pose, root=r), loaded(x, m, pose, root=r)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_a_checkpoint_from_before_the_root_sensor_loads_and_runs_without_it(tmp_path):
    torch.manual_seed(0)
    old = TransPose(root_sensor=False).eval()
    path = tmp_path / "old.pt"
    save_checkpoint(path, old, {})
    blob = torch.load(path, weights_only=True)
    del blob["model_config"]["root_sensor"]       # as those files were written
    torch.save(blob, path)
    loaded, _, _ = load_checkpoint(path)
    assert loaded.config["root_sensor"] is False and not loaded.wants_root
    x, m, pose = random_inputs(1, 3, batch_first=True)
    s = make_stream(loaded)
    s.reset(m, pose)
    with torch.no_grad():
        want = loaded(x[:, :1].expand(-1, 26, -1, -1))["joint_positions"][:, 20]  # padded window
        assert torch.allclose(s.step(x[:, 0])["joint_positions"], want, atol=1e-6)
