"""``fip-bridge evaluate`` end to end on motion files made here, with a random-weight model."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

from fip_bridge.body.shapes import BodyTable
from fip_bridge.cli import main
from fip_bridge.model import FIP, FIPStream, save_checkpoint
from fip_bridge.train.dataset import ClipProcessor
from fip_bridge.train.evaluate import (
    average_measurements, evaluate_checkpoint, evaluate_model, source_sequences,
)
from fip_bridge.train.metrics import METRICS, Accumulator, frame_errors
from fip_bridge.train.shards import ShardWriter

from motion_fixtures import smpl_joint_map, smpl_motion, write_smpl_bvh



@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp("eval")
    files = []
    for k, name in enumerate(("20_01.bvh", "21_01.bvh", "dataset-1_walk_normal_001.bvh")):
        write_smpl_bvh(d / name, smpl_motion(120 + 30 * k, fps=120, seed=k), fps=120)
        files.append(str(d / name))
    torch.manual_seed(0)
    model = FIP().eval()
    ckpt = d / "random.pt"
    save_checkpoint(ckpt, model, {"note": "random weights"})
    jmap = str(smpl_joint_map(d / "map.json"))
    seqs = list(source_sequences(files, seed=0, joint_map=jmap))
    return {"dir": d, "files": files, "ckpt": str(ckpt), "model": model, "map": jmap, "seqs": seqs,
            "base": evaluate_model(model, seqs)}


@pytest.mark.slow
def test_cli_json_is_one_object_with_metrics_per_corpus_and_a_report(setup, capsys, tmp_path):
    rep = tmp_path / "rep"
    rc = main(["evaluate", "--checkpoint", setup["ckpt"], "--source", *setup["files"],
               "--joint-map", setup["map"], "--json", "--report", str(rep), "--threads", "1"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)  # exactly one JSON document
    for k in (*METRICS, "frames", "per_corpus"):
        assert k in out
    assert set(out["per_corpus"]) == {"cmu-bvh", "bandai-1"}
    assert out["frames"] == sum(len(s) for s in setup["seqs"]) == 60 + 75 + 90
    assert out["per_corpus"]["cmu-bvh"]["frames"] == 135
    for m in ("SIP", "Ang", "Aang", "Pos", "Jitter"):
        assert np.isfinite(out[m]) and out[m] > 0
    assert out["Mesh"] is None  # subjects' own skeletons have no mesh
    assert out["Ang"] < 180 and out["SIP"] < 180
    rows = list(csv.DictReader(open(rep / "per_joint.csv")))
    assert len(rows) == 24 * 3 and {r["scope"] for r in rows} == {"overall", "cmu-bvh", "bandai-1"}
    pelvis = next(r for r in rows if r["scope"] == "overall" and r["name"] == "pelvis")
    assert float(pelvis["pos_mean_cm"]) == 0.0 and pelvis["ang_mean_deg"] == ""
    for png in ("metrics_violin.png", "joints_violin.png"):
        assert (rep / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((rep / "summary.json").read_text())["frames"] == out["frames"]


@pytest.mark.slow
def test_batched_stream_equals_the_sequence_forward(setup):
    """Padding, masking and batching performers change nothing: the streamed, batched
    metrics equal those of each sequence run alone through ``FIP.forward``."""
    model, seqs = setup["model"], setup["seqs"]
    ref = Accumulator()
    with torch.no_grad():
        for s in seqs:
            out = model(s.imu_norm[None], s.measurements[None], s.initial_pose()[None])
            ref.add(frame_errors(out["local_rotations"][0], out["global_rotations"][0],
                                 s.gt_local, s.rest_joints, 60.0))
    want = ref.summary()
    # all three in one batch / one sequence per batch
    for kw, got in (({}, setup["base"]), ({"batch_frames": 1}, evaluate_model(model, seqs, batch_frames=1))):
        for m in ("SIP", "Ang", "Aang", "Pos", "Jitter"):
            assert got[m] == pytest.approx(want[m], rel=1e-4, abs=1e-5), (m, kw)
        assert got["frames"] == want["frames"]


class _Delayed(FIPStream):
    """A runner that answers ``delay`` frames late (as a peer using future frames does)."""
    delay = 3

    def reset(self, measurements, initial_pose):
        self.queue = []
        return super().reset(measurements, initial_pose)

    def step(self, x):
        self.queue.append(super().step(x))
        if len(self.queue) <= self.delay:  # nothing to say yet: junk the evaluator must drop
            return {k: torch.zeros_like(v) for k, v in self.queue[-1].items()}
        return self.queue.pop(0)


class _DelayedFIP(FIP):
    def make_stream(self):
        return _Delayed(self)


def test_a_delayed_runner_is_aligned_and_flushed(setup):
    delayed = _DelayedFIP()
    delayed.load_state_dict(setup["model"].state_dict())
    delayed.eval()
    a, b = setup["base"], evaluate_model(delayed, setup["seqs"])
    for m in ("SIP", "Ang", "Aang", "Pos", "Jitter"):
        assert b[m] == pytest.approx(a[m], rel=1e-5), m


def test_average_shape_feeds_the_table_mean(setup):
    table = BodyTable.load()
    avg = average_measurements(table)
    for sex in (0, 1):
        rows = table.measurements[table.measurements[:, 0] == sex]
        assert torch.allclose(avg[sex][1:], rows[:, 1:].mean(0)) and avg[sex][0] == sex
    a = setup["base"]
    b = evaluate_model(setup["model"], setup["seqs"], average_shape=True)
    assert b["average_shape"] and not a["average_shape"]
    assert b["Pos"] != pytest.approx(a["Pos"], rel=1e-6)


def test_the_evaluation_set_is_seeded(setup):
    f = setup["files"][:1]
    x0 = next(source_sequences(f, seed=0, joint_map=setup["map"])).imu_norm
    x0b = next(source_sequences(f, seed=0, joint_map=setup["map"])).imu_norm
    x1 = next(source_sequences(f, seed=1, joint_map=setup["map"])).imu_norm
    assert torch.equal(x0, x0b) and not torch.equal(x0, x1)


@pytest.mark.slow
def test_dataset_split_with_table_bodies_scores_the_mesh(setup, tmp_path):
    """``--data``: shards written in the builder's format; table bodies carry a mesh."""
    proc = ClipProcessor(1, 0, setup["map"])
    from fip_bridge.motion.files import load_motions
    w = ShardWriter(tmp_path, "cmu_20", 10_000)
    for src in load_motions(setup["files"][:2]):
        for s in proc(src)[1]:
            w.add(s)
    w.flush()
    (tmp_path / "manifest.json").write_text(json.dumps(
        {"format": "fip-bridge-dataset/1", "shards": {"train": [], "val": [], "test": w.files}}))
    r = evaluate_checkpoint(setup["ckpt"], data=str(tmp_path), split="test")
    assert r["sequences"] == 4 and r["frames"] == 2 * (60 + 75)
    assert r["Mesh"] is not None and 0 < r["Mesh"] < 200
    assert r["per_corpus"]["cmu-bvh"]["frames"] == r["frames"]
    assert evaluate_checkpoint(setup["ckpt"], data=str(tmp_path), limit=1)["sequences"] == 1


def test_bad_invocations_fail_clearly(setup, capsys):
    assert main(["evaluate", "--checkpoint", setup["ckpt"]]) == 2
    assert "--source" in capsys.readouterr().err
    assert main(["evaluate", "--checkpoint", str(setup["dir"] / "nope.pt"), "--source",
                 *setup["files"]]) == 2
    assert "no checkpoint" in capsys.readouterr().err
