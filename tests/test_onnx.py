"""ONNX export of the streaming step: a valid graph, dynamic batch, ONNX Runtime parity
with FIPStream, and the ``export-onnx`` / ``bench`` commands end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from fip_bridge.cli import main
from fip_bridge.model import FIP, save_checkpoint
from fip_bridge.model.transpose import TransPose

onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")

from fip_bridge.model.fast import FastFIPStream  # noqa: E402
from fip_bridge.model.onnx_export import INPUTS, OUTPUTS, export, graph_inputs, parity  # noqa: E402



@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    torch.manual_seed(0)
    model = FIP().eval()
    path = export(model, tmp_path_factory.mktemp("onnx") / "step.onnx")
    return model, path


def test_graph_is_valid_with_dynamic_batch(exported):
    model, path = exported
    graph = onnx.load(str(path))
    onnx.checker.check_model(graph)
    assert [i.name for i in graph.graph.input] == list(INPUTS)
    assert [o.name for o in graph.graph.output] == list(OUTPUTS)
    assert all(i.type.tensor_type.shape.dim[0].dim_param == "batch" for i in graph.graph.input)
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    for b in (1, 3):
        fast = FastFIPStream(model, backend="torch")
        fast.reset(torch.tensor([[1.0, 1.8, 0.6, 0.9]] * b), torch.eye(3).expand(b, 15, 3, 3))
        x = torch.randn(b, 5, 12)
        feeds = graph_inputs(fast, x)
        out = session.run(None, feeds)
        ref = fast.step(x)
        assert out[0].shape == (b, 5, 3) and out[3].shape == (b, 24, 3, 3)
        assert [o.shape for o in out[4:]] == [feeds[k].shape for k in INPUTS[1:4]]
        for name, value in zip(OUTPUTS[:4], out[:4]):
            assert np.abs(value - ref[name].numpy()).max() < 1e-4


def test_the_step_graph_never_reads_the_batch_size(exported):
    """A reshape or expand by ``x.shape[0]`` exports as Shape -> Gather -> Unsqueeze ->
    Concat, nodes that run every frame; the step reshapes by -1 instead (``pack_state``)."""
    _, path = exported
    ops = [n.op_type for n in onnx.load(str(path)).graph.node]
    assert "Shape" not in ops and len(ops) < 320, len(ops)


def test_parity_with_fipstream(exported):
    model, path = exported
    result = parity(model, path, frames=100, batch=3)
    assert result["frames"] == 100 and set(result["max_abs_diff"]) == set(OUTPUTS[:4])
    assert result["max"] <= 1e-4, result
    assert result["max_abs_diff"]["joint_positions"] < 1e-6


def test_export_command(tmp_path, capsys):
    torch.manual_seed(1)
    ckpt = tmp_path / "fip.pt"
    save_checkpoint(ckpt, FIP().eval(), {}, {})
    out = tmp_path / "step.onnx"
    assert main(["export-onnx", "--checkpoint", str(ckpt), "--out", str(out), "--frames", "20",
                 "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["ok"] and result["parity"]["frames"] == 20 and out.stat().st_size == result["bytes"]
    assert 1e6 < result["bytes"] < 15e6
    peer = tmp_path / "peer.pt"
    save_checkpoint(peer, TransPose().eval(), {}, {})
    assert main(["export-onnx", "--checkpoint", str(peer), "--out", str(out)]) == 2
    assert "only FIP" in capsys.readouterr().err
    assert main(["export-onnx", "--checkpoint", str(tmp_path / "none.pt"), "--out", str(out)]) == 2


@pytest.mark.slow
def test_bench_model_command(capsys):
    assert main(["bench", "model", "--frames", "3", "--warmup", "1", "--performers", "1", "2",
                 "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["machine"]["cores"] >= 1 and result["threads"] == 1
    runners = {r["runner"] for r in result["results"]}
    assert {"FIPStream (eager)", "FastFIPStream (torch)"} <= runners
    assert any(r.startswith("ONNX Runtime") for r in runners)
    assert any(r.startswith("TransPose") for r in runners)
    assert {r["performers"] for r in result["results"]} == {1, 2}
    assert all(r["median_ms"] > 0 and r["p99_ms"] >= r["median_ms"] for r in result["results"])


def test_bench_server_reports_a_missing_module(monkeypatch, capsys):
    import sys
    monkeypatch.setitem(sys.modules, "fip_bridge.server.bench", None)   # import now fails
    assert main(["bench", "server", "--seconds", "1"]) == 2
    assert "server benchmark is not installed" in capsys.readouterr().err


@pytest.mark.slow
def test_int8_runner_is_quantized_and_close_to_float(exported, caplog):
    """``onnx-int8`` (the server's default) runs int8 matrix products: not bit-equal to the
    float graph, but close; its accuracy on real motion is checked in test_default_model."""
    from fip_bridge.model.bench import random_inputs
    from fip_bridge.model.runners import make_runner, resolve_runner
    model, _ = exported
    assert resolve_runner("auto") == "onnx-int8"
    with pytest.raises(ValueError, match="runner must be one of"):
        resolve_runner("int4")
    flt, q8 = make_runner(model, "onnx"), make_runner(model, "onnx-int8")
    assert q8.backend == "onnxruntime-int8" and flt.backend == "onnxruntime"
    x, meas, pose = random_inputs(2, 60, 0)
    flt.reset(meas, pose)
    q8.reset(meas, pose)
    worst = 0.0
    for t in range(60):
        a, b = flt.step(x[t]), q8.step(x[t])
        worst = max(worst, float((a["joint_positions"] - b["joint_positions"]).abs().max()))
        r = b["global_rotations"]
        assert torch.isfinite(r).all()
        assert torch.allclose(r @ r.transpose(-1, -2), torch.eye(3).expand_as(r), atol=1e-4)
    assert 0.0 < worst < 0.05, worst   # quantized (not the float graph), yet centimetre-close
    q8.reset_rows([1], meas[1:], pose[1:])   # restarts work on the quantized runner too
    assert torch.isfinite(q8.step(x[0])["joint_positions"]).all()
    # exactly the six LSTM layers' products are int8 (2 integral, 2 per half-body regressor)
    import io
    import onnx
    from fip_bridge.model.fast import prepare
    from fip_bridge.model.onnx_export import export, int8_shapes, quantize_int8
    buf = io.BytesIO()
    export(model, buf)
    import logging
    with caplog.at_level(logging.INFO):   # the quantizer's chatter never reaches the log
        g = onnx.load_from_string(quantize_int8(buf.getvalue(), int8_shapes(prepare(model))))
    assert not [r for r in caplog.records if "onnxruntime" in r.pathname], caplog.records[:3]
    ops = [n.op_type for n in g.graph.node]
    assert ops.count("DynamicQuantizeLinear") == 6 and len(int8_shapes(prepare(model))) == 4
