"""The batch frame encoder gives exactly the bytes of packing ``frame_message`` (the SPEC's
canonical encoding), for every convention, with and without root and positions."""

from __future__ import annotations

import numpy as np
import pytest

from fip_bridge.outputs import protocol as proto
from fip_bridge.outputs.frame_codec import FrameEncoder, finish
from fip_bridge.outputs.pose import ALL_FLAGS, PerformerPose


def _poses(k, seed, root=True):
    g = np.random.default_rng(seed)
    out = []
    for i in range(k):
        q = g.normal(size=(24, 4)).astype(np.float32)
        q[3] = (0.0, -0.0, 1.0, -0.0)          # signed zeros must leave as +0.0
        out.append(PerformerPose(
            performer=int(g.integers(0, 2**31 - 1)) if i else 0, seq=int(g.integers(0, 2**40)),
            t_us=int(g.integers(0, 2**62)), local_quats=q,
            root_position=g.normal(size=3).astype(np.float32) if root else None,
            global_quats=q, world_positions=g.normal(size=(24, 3)).astype(np.float32),
            flags=int(g.integers(0, ALL_FLAGS + 1)), latency_us=int(g.integers(0, 70000))))
    return out


@pytest.mark.parametrize("convention", proto.CONVENTIONS)
@pytest.mark.parametrize("positions", [False, True])
@pytest.mark.parametrize("root", [False, True])
def test_batch_bytes_equal_the_reference_packing(convention, positions, root):
    enc = FrameEncoder()
    for k, seed in ((1, 0), (5, 1), (64, 2), (3, 3)):   # the buffers grow, then are reused
        poses = _poses(k, seed, root)
        parts = enc.encode(poses, convention, positions)
        for p, (head, tail) in zip(poses, parts):
            want = proto._pack(proto.frame_message(p, convention, positions))
            assert finish(head, p.latency_us, tail) == want
            assert proto.encode_frame(p, convention, positions) == want


def test_refuses_what_frame_message_refuses():
    enc = FrameEncoder()
    p = _poses(2, 4)
    p[1].local_quats = p[1].local_quats.copy()
    p[1].local_quats[5, 2] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        enc.encode(p, "unity")
    q = _poses(1, 5)[0]
    q.flags = 64
    with pytest.raises(ValueError, match="flag"):
        enc.encode([q], "unity")
