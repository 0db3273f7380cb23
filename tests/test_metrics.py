"""The paper's metrics against hand-computed cases."""

from __future__ import annotations

import math

import pytest
import torch

from fip_bridge.body import kinematics as K
from fip_bridge.body import rotations as R
from fip_bridge.body.joints import JOINT_INDEX, PARENTS, REGRESSED_JOINTS
from fip_bridge.train.metrics import Accumulator, frame_errors, jitter, root_fk

T = 5
ELBOW, WRIST, HAND = JOINT_INDEX["L_elbow"], JOINT_INDEX["L_wrist"], JOINT_INDEX["L_hand"]


def _rest() -> torch.Tensor:
    """A stick skeleton whose left forearm and hand lie exactly along +X."""
    off = torch.zeros(24, 3, dtype=torch.float64)
    for j in range(1, 24):
        off[j] = torch.tensor([0.0, 0.1, 0.0]) if j % 2 else torch.tensor([0.0, -0.1, 0.05])
    off[ELBOW] = torch.tensor([0.3, 0.0, 0.0])
    off[WRIST] = torch.tensor([0.25, 0.0, 0.0])
    off[HAND] = torch.tensor([0.08, 0.0, 0.0])
    rest = torch.zeros(24, 3, dtype=torch.float64)
    for j in range(1, 24):
        rest[j] = rest[PARENTS[j]] + off[j]
    return rest + torch.tensor([0.2, 0.9, -0.1])  # not at the origin: metrics root-align


def _globals15(local: torch.Tensor) -> torch.Tensor:
    glob = K.local_to_global(torch.cat((torch.eye(3, dtype=local.dtype).expand(T, 1, 3, 3),
                                        local[:, 1:]), 1))
    return glob[:, list(REGRESSED_JOINTS)]


def test_ninety_degrees_at_one_elbow_gives_exact_values():
    rest = _rest()
    gt = torch.eye(3, dtype=torch.float64).repeat(T, 24, 1, 1)
    pred = gt.clone()
    pred[:, ELBOW] = R.axis_angle_to_matrix(torch.tensor([0.0, 0.0, math.pi / 2], dtype=torch.float64))
    # two vertices: one riding rigidly on the wrist, one on the pelvis
    verts = torch.stack((rest[WRIST], rest[0] + torch.tensor([0.0, 0.0, 0.1], dtype=torch.float64)))
    weights = torch.zeros(2, 24, dtype=torch.float64)
    weights[0, WRIST], weights[1, 0] = 1.0, 1.0
    e = frame_errors(pred, _globals15(pred), gt, rest, 60.0, mesh=(verts, weights))
    s2 = math.sqrt(2.0)
    assert torch.allclose(e["ang"][:, REGRESSED_JOINTS.index(ELBOW)], torch.full((T,), 90.0, dtype=torch.float64))
    assert torch.allclose(e["ang"].mean(-1), torch.full((T,), 6.0, dtype=torch.float64))  # 90 / 15
    assert torch.all(e["sip"] == 0)  # hips and shoulders untouched
    # Aang: elbow, wrist and hand all turned in the global frame: 3 x 90 / 24
    assert torch.allclose(e["aang"].mean(-1), torch.full((T,), 11.25, dtype=torch.float64))
    # Pos: the wrist swings 0.25 m through 90 deg, the hand 0.33 m: chord = sqrt(2) r
    assert torch.allclose(e["pos"][:, WRIST], torch.full((T,), 25 * s2, dtype=torch.float64))
    assert torch.allclose(e["pos"][:, HAND], torch.full((T,), 33 * s2, dtype=torch.float64))
    assert torch.allclose(e["pos"].mean(-1), torch.full((T,), 58 * s2 / 24, dtype=torch.float64))
    assert torch.allclose(e["mesh"], torch.full((T,), 25 * s2 / 2, dtype=torch.float64))
    assert float(e["jitter"].max()) < 1e-9 and e["jitter"].shape == (T - 3, 24)


def test_ground_truth_is_compared_in_the_root_frame():
    """The pelvis's world rotation is not the network's error: a prediction equal to the
    true pose seen from the pelvis scores zero everywhere."""
    rest = _rest()
    g = torch.Generator().manual_seed(3)
    gt = R.axis_angle_to_matrix(0.5 * torch.randn(T, 24, 3, generator=g, dtype=torch.float64))
    pred = gt.clone()
    pred[:, 0] = torch.eye(3, dtype=torch.float64)
    glob_rf, pos_rf = root_fk(gt, rest)
    glob_w, pos_w = K.forward_kinematics(gt, rest)
    root_t = glob_w[:, :1].transpose(-1, -2)
    assert torch.allclose(glob_rf, root_t @ glob_w, atol=1e-12)
    assert torch.allclose(pos_rf, (root_t @ (pos_w - pos_w[:, :1])[..., None])[..., 0], atol=1e-12)
    e = frame_errors(pred, glob_rf[:, list(REGRESSED_JOINTS)], gt, rest, 60.0)
    for k in ("ang", "aang", "pos"):
        assert float(e[k].abs().max()) < 1e-4, k
    assert e["mesh"] is None


def test_aang_takes_the_not_estimated_joints_from_the_ground_truth():
    rest = _rest()
    gt = torch.eye(3, dtype=torch.float64).repeat(T, 24, 1, 1)
    pred = gt.clone()
    gt[:, WRIST] = R.axis_angle_to_matrix(torch.tensor([0.0, 0.0, math.pi / 2], dtype=torch.float64))
    e = frame_errors(pred, _globals15(pred), gt, rest, 60.0)
    assert torch.all(e["ang"] == 0) and torch.all(e["aang"] == 0)
    # but the position of the hand (on the true bent wrist) still differs: 0.08 m at 90 deg
    assert torch.allclose(e["pos"][:, HAND], torch.full((T,), 8 * math.sqrt(2), dtype=torch.float64))


def test_jitter_of_constant_velocity_is_zero_and_of_a_cubic_is_six_c():
    fps = 60.0
    t = torch.arange(20, dtype=torch.float64)[:, None, None] / fps
    line = torch.tensor([0.3, -1.0, 2.0], dtype=torch.float64) * t + 0.5
    assert float(jitter(line, fps).abs().max()) < 1e-9
    c = torch.tensor([1.0, 2.0, 2.0], dtype=torch.float64)  # |c| = 3
    cubic = c * t ** 3 + 0.1 * t ** 2 - t
    j = jitter(cubic, fps)
    assert j.shape == (17, 1)
    assert torch.allclose(j, torch.full_like(j, 6 * 3 / 1000.0), atol=1e-9)  # 18 m/s^3


def test_accumulator_weights_every_frame_once():
    rest = _rest()
    a = Accumulator(keep=True)
    gt = torch.eye(3, dtype=torch.float64).repeat(T, 24, 1, 1)
    bent = gt.clone()
    bent[:, ELBOW] = R.axis_angle_to_matrix(torch.tensor([0.0, 0.0, math.pi / 2], dtype=torch.float64))
    a.add(frame_errors(bent, _globals15(bent), gt, rest, 60.0))             # 5 frames at 6 deg
    gt3 = torch.eye(3, dtype=torch.float64).repeat(3 * T, 24, 1, 1)
    straight = gt3.clone()
    a.add(frame_errors(straight, K.local_to_global(straight)[:, list(REGRESSED_JOINTS)], gt3, rest, 60.0))
    s = a.summary()
    assert s["frames"] == 4 * T
    assert s["Ang"] == pytest.approx(6.0 * T / (4 * T))
    assert s["Mesh"] is None and s["SIP"] == 0 and s["Jitter_gt"] == pytest.approx(0, abs=1e-9)
    assert a.stacked("ang").shape == (4 * T, 15)
