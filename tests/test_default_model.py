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
    assert blob["extra"]["training"]["epochs_done"] == 2.5
    assert blob["model_config"]["shape_fusion"] == "concat"
    model, config, _ = load_default()
    assert isinstance(model, FIP) and not model.training and config["ablation"] == "none"


@pytest.mark.skipif(not (MOCAP / "cmu-asfamc.tar.xz").is_file(), reason="open corpus missing")
def test_default_model_matches_the_model_cards_quick_check():
    r = subprocess.run([sys.executable, "-m", "fip_bridge.cli", "evaluate", "--checkpoint",
                        "default", "--source", str(MOCAP / "cmu-asfamc.tar.xz"), "--json",
                        "--quiet"], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    got = json.loads(r.stdout)
    assert got["frames"] == 11330 and got["sequences"] == 14
    card = {"SIP": 18.89, "Ang": 11.84, "Aang": 8.85, "Pos": 6.62, "Jitter": 1.85}
    for k, v in card.items():
        assert abs(got[k] - v) < 0.05, (k, got[k], v)
