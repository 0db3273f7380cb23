"""Training: the losses, overfitting a short clip, bit-for-bit resume, and DDP with two
CPU processes under torchrun, all on a small dataset built by the real builder."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import torch

from fip_bridge.model import FIP, load_checkpoint
from fip_bridge.train.dataset import build_dataset
from fip_bridge.train.train import TrainConfig, WindowData, losses, train

from motion_fixtures import smpl_joint_map, smpl_motion, write_smpl_bvh

TINY = dict(batch=2, window=30, val_windows=4, checkpoint_every=2, threads=1)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    d = tmp_path_factory.mktemp("clips")
    for k, subject in enumerate(("30", "31", "32", "33", "34", "35")):
        write_smpl_bvh(d / f"{subject}_01.bvh", smpl_motion(240, fps=120, seed=k), fps=120)
    out = d / "ds"
    build_dataset(sorted(d.glob("*.bvh")), out, bodies=1, seed=0,
                  joint_map=str(smpl_joint_map(d / "map.json")), workers=1, progress=False)
    return out


@pytest.mark.slow
def test_targets_are_in_the_root_frame(dataset):
    data = WindowData(dataset, "train")
    assert data.x.shape[1:] == (5, 12) and data.pos.shape[1:] == (19, 3)
    rot = data.rot.unflatten(-1, (3, 3))
    assert torch.allclose(rot @ rot.transpose(-1, -2), torch.eye(3).expand_as(rot), atol=1e-4)
    w = data.sample(3, 20, torch.Generator().manual_seed(0))
    assert w["x"].shape == (3, 20, 5, 12) and w["initial_pose"].shape == (3, 15, 3, 3)
    assert torch.equal(w["initial_pose"].flatten(-2), w["rot"][:, 0])


@pytest.mark.slow
def test_speed_augmentation_resamples_the_clip(dataset):
    """A window at speed s reads the clip at frames off + s k: at s = 1 it is the plain
    window, at s = 2 every other stored frame with root-relative accelerations x 4."""
    data = WindowData(dataset, "train")
    seq, off = torch.tensor([0, 1]), torch.tensor([3, 5])
    plain = data.windows(seq, off, 40)
    one = data.windows(seq, off, 40, torch.ones(2, dtype=torch.float64))
    for k in plain:
        assert torch.equal(plain[k], one[k]), k
    two = data.windows(seq, off, 20, torch.full((2,), 2.0, dtype=torch.float64))
    every_other = data.windows(seq, off, 40)
    assert torch.allclose(two["pos"], every_other["pos"][:, ::2])
    assert torch.allclose(two["x"][..., :3], 4 * every_other["x"][:, ::2, ..., :3])
    assert torch.allclose(two["x"][..., 3:], every_other["x"][:, ::2, ..., 3:])
    half = data.windows(seq, off, 3, torch.full((2,), 0.5, dtype=torch.float64))
    mid = (every_other["pos"][:, 0] + every_other["pos"][:, 1]) / 2   # frame 0.5: the midpoint
    assert torch.allclose(half["pos"][:, 1], mid, atol=1e-6)
    drawn = data.sample(8, 30, torch.Generator().manual_seed(0), (0.8, 1.25))
    assert drawn["x"].shape == (8, 30, 5, 12) and drawn["mask"].any(1).all()
    with pytest.raises(ValueError, match="speed range"):
        train(dataset, "unused.pt", TrainConfig(epochs=1, speed_range=(1.25, 0.8), **TINY),
              progress=False)


@pytest.mark.slow
def test_body_mixing_poses_one_clips_upper_body_on_anothers_legs(dataset, tmp_path):
    """A mixed window is one clip's root, legs and body with another clip's upper body:
    every target comes from the clip its joint was taken from, a clip mixed with itself
    gives back its stored targets, and the sensors are synthesised from the mixed motion."""
    from fip_bridge.body.joints import REGRESSED_JOINTS, UPPER_BODY_JOINTS
    data = WindowData(dataset, "train", poses=True)
    w = int(data.lens.min())                  # a whole clip: the donor's window starts at 0
    a, b = 0, len(data.lens) - 1
    assert data.meas[a].tolist() != data.meas[b].tolist()   # two bodies
    seq, off = torch.tensor([b]), torch.tensor([0])
    stored_a = data.windows(torch.tensor([a]), off, w)
    stored_b = data.windows(seq, off, w)
    gen = torch.Generator().manual_seed(0)
    data.weights = torch.nn.functional.one_hot(torch.tensor(b), len(data.lens)).double()
    self_mixed = data.mixed(seq, off, w, gen)          # the donor is the window itself
    assert torch.allclose(self_mixed["pos"], stored_b["pos"], atol=1e-5)
    assert torch.allclose(self_mixed["rot"], stored_b["rot"], atol=1e-5)
    data.weights = torch.nn.functional.one_hot(torch.tensor(a), len(data.lens)).double()
    mixed = data.mixed(seq, off, w, gen)
    up = [i for i, j in enumerate(REGRESSED_JOINTS) if j in UPPER_BODY_JOINTS]
    legs = [i for i, j in enumerate(REGRESSED_JOINTS) if j not in UPPER_BODY_JOINTS]
    assert torch.allclose(mixed["rot"][..., up, :], stored_a["rot"][..., up, :], atol=1e-5)
    assert torch.allclose(mixed["rot"][..., legs, :], stored_b["rot"][..., legs, :], atol=1e-5)
    assert torch.allclose(mixed["pos"][..., [0, 1, 3, 4, 6, 7], :],     # hips, knees, ankles
                          stored_b["pos"][..., [0, 1, 3, 4, 6, 7], :], atol=1e-5)
    assert not torch.allclose(mixed["pos"], stored_b["pos"], atol=1e-3)
    assert mixed["x"].shape == stored_b["x"].shape and torch.isfinite(mixed["x"]).all()
    # the legs' sensors follow the lower-body clip, the arms' the upper-body one
    err = lambda x, y, rows: float((x[..., rows, :9] - y[..., rows, :9]).abs().mean())
    assert err(mixed["x"], stored_b["x"], [2, 3]) < err(mixed["x"], stored_a["x"], [2, 3])
    assert err(mixed["x"], stored_a["x"], [0, 1]) < err(mixed["x"], stored_b["x"], [0, 1])
    # in sample: that share of the windows is mixed; without mixing nothing changes
    data = WindowData(dataset, "train", poses=True)
    plain = data.sample(6, 30, torch.Generator().manual_seed(2))
    again = data.sample(6, 30, torch.Generator().manual_seed(2), mixing=0.0)
    assert all(torch.equal(plain[k], again[k]) for k in plain)
    some = data.sample(6, 30, torch.Generator().manual_seed(2), mixing=1.0)
    assert not torch.equal(some["x"], plain["x"]) and torch.equal(some["skeleton"], plain["skeleton"])
    # the peer's root sensor comes from the same synthesised IMUs as the other five
    peer = WindowData(dataset, "train", root=True, poses=True)
    mixed_root = peer.mixed(torch.tensor([b]), off, w, torch.Generator().manual_seed(0))["root"]
    assert mixed_root.shape == peer.windows(seq, off, w)["root"].shape
    assert not torch.equal(mixed_root, peer.windows(seq, off, w)["root"])   # a fresh draw
    with pytest.raises(RuntimeError, match="poses=True"):
        WindowData(dataset, "train").sample(2, 30, torch.Generator(), mixing=0.5)
    with pytest.raises(ValueError, match="body mixing"):
        train(dataset, "unused.pt", TrainConfig(epochs=1, body_mixing=1.5, **TINY), progress=False)
    r = subprocess.run([sys.executable, "-m", "fip_bridge.cli", "train", "--data", str(dataset),
                        "--out", str(tmp_path / "mix.pt"), "--epochs", "1", "--batch", "2",
                        "--window", "30", "--threads", "1", "--body-mixing", "0.5", "--quiet"],
                       capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-2000:]
    assert load_checkpoint(tmp_path / "mix.pt")[1]["body_mixing"] == 0.5


@pytest.mark.slow
def test_init_starts_from_a_checkpoint(dataset, tmp_path):
    """``--init``: the weights of a checkpoint, a fresh optimiser; another architecture is
    refused by name."""
    cfg = TrainConfig(epochs=1, **TINY)
    first = train(dataset, tmp_path / "a.pt", cfg, progress=False, stop_after=1)
    assert first["step"] == 1
    zero = TrainConfig(epochs=1, lr=0.0, init=str(tmp_path / "a.pt"), **{**TINY, "threads": 1})
    train(dataset, tmp_path / "b.pt", zero, progress=False, stop_after=1)
    a, _, _ = load_checkpoint(tmp_path / "a.pt")
    b, _, _ = load_checkpoint(tmp_path / "b.pt")   # lr 0: the step changed nothing
    for (k, va), vb in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(va, vb), k
    with pytest.raises(ValueError, match="different architecture"):
        train(dataset, tmp_path / "c.pt", TrainConfig(epochs=1, ablation="mlp-ik",
              init=str(tmp_path / "a.pt"), **TINY), progress=False, stop_after=1)


@pytest.mark.slow
def test_a_model_overfits_a_short_clip(dataset):
    torch.manual_seed(0)
    data = WindowData(dataset, "train")
    batch = data.sample(2, 30, torch.Generator().manual_seed(1))
    model = FIP(dropout=0.0)
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    first = None
    for _ in range(250):
        loss = losses(model(batch["x"], batch["measurements"], batch["initial_pose"]), batch, 10.0)
        opt.zero_grad()
        loss["total"].backward()
        opt.step()
        first = float(loss["total"].detach()) if first is None else first
    assert float(loss["total"].detach()) < first / 10, (first, float(loss["total"]))


@pytest.mark.slow
def test_resume_continues_bit_for_bit(dataset, tmp_path):
    """Stopped after 3 of 32 steps (mid-epoch, 16 steps an epoch), resumed across the epoch
    end to the last step: the same weights as a run straight through."""
    cfg = TrainConfig(epochs=2, **TINY)
    straight = train(dataset, tmp_path / "a.pt", cfg, progress=False)
    half = train(dataset, tmp_path / "b.pt", cfg, progress=False, stop_after=3)
    assert not half["done"] and half["step"] == 3 < straight["step"] // 2   # mid-epoch 1
    resumed = train(dataset, tmp_path / "b.pt", cfg, progress=False, resume=True)
    assert resumed["done"] and resumed["step"] == straight["step"]
    a, _, extra = load_checkpoint(tmp_path / "a.pt")
    b, _, _ = load_checkpoint(tmp_path / "b.pt")
    for (k, va), vb in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(va, vb), k
    assert extra["training"]["step"] == straight["step"]
    rows = [json.loads(l) for l in (tmp_path / "a.metrics.jsonl").read_text().splitlines()]
    assert rows and all(r["val_pos_cm"] > 0 for r in rows)
    assert (tmp_path / "a.png").stat().st_size > 5_000


@pytest.mark.slow
def test_ddp_with_two_cpu_processes(dataset, tmp_path):
    out = tmp_path / "ddp.pt"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone",
                        "--nproc_per_node", "2", "-m", "fip_bridge.cli", "train", "--data",
                        str(dataset), "--out", str(out), "--epochs", "2", "--batch", "2",
                        "--window", "30", "--threads", "1", "--quiet"],
                       capture_output=True, text=True, env=env, timeout=240)
    assert r.returncode == 0, r.stderr[-2000:]
    _, cfg, extra = load_checkpoint(out)
    assert extra["training"]["world_size"] == 2 and extra["training"]["step"] >= 1


@pytest.mark.slow
def test_compare_scores_models_on_the_same_sequences(dataset, tmp_path):
    from fip_bridge.train.compare import compare
    paths = []
    for arch, ab in (("fip", "none"), ("fip", "mlp-ik"), ("transpose", "none")):
        p = tmp_path / f"{arch}-{ab}.pt"
        train(dataset, p, TrainConfig(arch=arch, ablation=ab, epochs=1, **TINY), progress=False,
              stop_after=1)
        paths.append(str(p))
    out = compare(paths, str(dataset), split="train", average_shape_of=paths[0], frames=30, rounds=1)
    labels = [r["model"] for r in out["rows"]]
    assert labels[0].startswith("FIP (full)") and labels[1].startswith("average shape")
    assert labels[2].startswith("MLP IK solver") and labels[3].startswith("TransPose")
    frames = {r["frames"] for r in out["rows"]}
    assert len(frames) == 1 and frames.pop() > 0  # the same sequences for every model
    for r in out["rows"]:
        assert 0 < r["Ang"] < 180 and r["Pos"] > 0 and r["step_ms_median"] > 0
    assert out["markdown"].count("\n") == len(out["rows"]) + 1


@pytest.mark.slow
def test_no_skeleton_supervision_trains_without_the_skeleton_loss(dataset, tmp_path):
    """Paper Table 3's "no skeleton supervision": the full model, the skeleton term left out
    of the loss it trains on (still reported, so the card can show what it costs)."""
    torch.manual_seed(0)
    model = FIP()
    batch = WindowData(dataset, "train").sample(2, 30, torch.Generator().manual_seed(0))
    with torch.no_grad():
        out = model(batch["x"], batch["measurements"], batch["initial_pose"])
    full, ablated = losses(out, batch, 10.0), losses(out, batch, 10.0, drop=("skeleton",))
    assert float(full["skeleton"]) > 0 and torch.equal(full["skeleton"], ablated["skeleton"])
    assert torch.allclose(full["total"] - ablated["total"], 10.0 * full["skeleton"])
    p = tmp_path / "noskel.pt"
    train(dataset, p, TrainConfig(ablation="no-skeleton-supervision", epochs=1, **TINY),
          progress=False, stop_after=1)
    _, _, extra = load_checkpoint(p)
    assert extra["training"]["ablation"] == "no-skeleton-supervision"


@pytest.mark.slow
def test_bench_train_times_both_precisions():
    """``fip-bridge bench train`` prints float32 and bfloat16 step times and their ratio
    (the speed itself is the benchmark's to report, not this test's)."""
    r = subprocess.run([sys.executable, "-m", "fip_bridge.cli", "bench", "train", "--batch", "1",
                        "--window", "20", "--rounds", "1", "--json"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    assert set(out["median_s"]) == {"float32", "bfloat16"} and min(out["median_s"].values()) > 0
    assert out["speedup_bf16"] > 0 and out["machine"]["torch_threads"] == 1


@pytest.mark.slow
def test_the_table_script_trains_every_stage_resumably_and_summarises(dataset, tmp_path):
    """``examples/train_table.sh`` (the card's same-budget table): stage 1 then the shipped
    model's fine-tunes, each from the previous stage, for FIP and the peer (two shards at
    once, ``PARALLEL=2``); evaluated and summarised; run again, it trains nothing more."""
    out = tmp_path / "table"
    env = dict(os.environ, ROWS="none transpose", FINETUNE="2", DATA=str(dataset), PARALLEL="2",
               TEST=f"--data {dataset} --split test", OMP_NUM_THREADS="1")
    cmd = ["bash", "examples/train_table.sh", str(out), "0", "0.01"]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    for row in ("none", "transpose"):
        _, cfg, extra = load_checkpoint(out / f"{row}-s0-w1200.pt")   # the second fine-tune
        assert cfg["init"] == str(out / f"{row}-s0-speed.pt") and cfg["window"] == 1200
        assert cfg["arch"] == ("fip" if row == "none" else "transpose") and extra["training"]["step"] == 1
        assert tuple(load_checkpoint(out / f"{row}-s0-speed.pt")[1]["speed_range"]) == (0.8, 1.25)
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) == {f"{row} {s}" for row in ("none", "transpose")
                            for s in ("test-n1", "test-n4", "val-n1")}
    assert all(0 < v["SIP"][0] < 180 and v["SIP"][2] == 1 for v in summary.values())
    assert all((out / f"shard-{k}.log").exists() for k in (0, 1))
    stamps = {p.name: p.stat().st_mtime_ns for p in out.glob("*.pt")}
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("*.pt")} == stamps
