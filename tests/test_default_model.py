"""The shipped default model: it loads safely and reproduces the model card's quick check."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch

from fip_bridge.model import DEFAULT_CHECKPOINT, FIP, load_default

from motion_fixtures import MOCAP


def test_default_model_is_shipped_small_and_plain():
    assert DEFAULT_CHECKPOINT.stat().st_size < 15e6
    blob = torch.load(DEFAULT_CHECKPOINT, weights_only=True)  # no pickled code inside
    # trained on the canonical labels (motion/canonical.py), which the evaluation now uses
    assert blob["extra"]["labels"] == "canonical"
    assert blob["extra"]["lineage"][-1]["labels"] == "canonical"
    assert blob["model_config"]["shape_fusion"] == "concat"
    model, config, _ = load_default()
    assert isinstance(model, FIP) and not model.training and config["ablation"] == "none"


@pytest.mark.slow
@pytest.mark.skipif(not (MOCAP / "cmu-asfamc.tar.xz").is_file(), reason="open corpus missing")
@pytest.mark.parametrize("runner, tol", [("eager", 0.05), ("onnx-int8", 0.1)])
def test_default_model_matches_the_model_cards_quick_check(runner, tol):
    """The reference, and the int8 runner the server uses by default: within 0.1 of it."""
    if runner != "eager":
        pytest.importorskip("onnxruntime")
    r = subprocess.run([sys.executable, "-m", "fip_bridge.cli", "evaluate", "--checkpoint",
                        "default", "--source", str(MOCAP / "cmu-asfamc.tar.xz"), "--json",
                        "--quiet", "--runner", runner], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    got = json.loads(r.stdout)
    assert got["frames"] == 11330 and got["sequences"] == 14 and got["runner"] == runner
    card = {"SIP": 15.59, "Ang": 9.81, "Aang": 7.62, "Pos": 6.35, "Jitter": 2.00}
    for k, v in card.items():
        assert abs(got[k] - v) < tol, (k, got[k], v)
