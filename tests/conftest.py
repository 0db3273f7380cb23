"""What every test shares: one torch thread (two cores, shared with the server, the sender
and the receivers a test starts), and one random-weight FIP checkpoint for the session.

``python3 -m pytest -m "not slow"`` leaves out the tests marked ``slow`` (subprocesses that
load the model, real corpora, training runs): the developer's answer in under a minute.
CI (``.ci/run``) runs every test."""

from __future__ import annotations

import pytest
import torch

from server_fixtures import make_checkpoint

torch.set_num_threads(1)


@pytest.fixture(scope="session")
def ckpt(tmp_path_factory):
    """A random-weight FIP checkpoint (the real architecture), written once; read-only."""
    return make_checkpoint(tmp_path_factory.mktemp("model") / "random.pt")
