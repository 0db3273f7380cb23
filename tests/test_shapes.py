"""The shipped body table and the shape helpers (fip_bridge.body.shapes)."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from fip_bridge.body import shapes
from fip_bridge.body.joints import JOINT_NAMES, PARENTS, POSITION_JOINTS
from fip_bridge.body.rotations import axis_angle_to_matrix

LEFT = [i for i, n in enumerate(JOINT_NAMES) if n.startswith("L_")]
RIGHT = [i for i, n in enumerate(JOINT_NAMES) if n.startswith("R_")]


@pytest.fixture(scope="module")
def table() -> shapes.BodyTable:
    return shapes.BodyTable.load()


@pytest.mark.slow
def test_loads_without_anny_or_training_tools():
    code = (
        "import sys\n"
        "for m in ('anny', 'tqdm', 'matplotlib'): sys.modules[m] = None\n"
        "from fip_bridge.body.shapes import BodyTable\n"
        "t = BodyTable.load()\n"
        "print(len(t))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert int(out.stdout) >= 2000


def test_size_and_sexes(table):
    n = len(table)
    assert n >= 2000
    assert table.measurements.shape == (n, 4) and table.rest_joints.shape == (n, 24, 3)
    assert set(table.sex.tolist()) == {0, 1}
    assert abs(table.sex.float().mean().item() - 0.5) < 0.05
    assert torch.equal(table.measurements[:, 0], table.sex.float())


def test_plausible_ranges(table):
    m, female = table.measurements, table.sex == 1
    h = m[:, 1]
    assert h[~female].min() >= 1.55 and h[~female].max() <= 2.0
    assert h[female].min() >= 1.48 and h[female].max() <= 1.9
    assert h[~female].median() - h[female].median() > 0.08  # men taller on average
    assert ((m[:, 2] / h > 0.25) & (m[:, 2] / h < 0.33)).all()  # arm / height
    assert ((m[:, 3] / h > 0.43) & (m[:, 3] / h < 0.55)).all()  # leg / height
    assert h.std() > 0.06  # a real spread, not one body


def test_t_pose(table):
    j = table.rest_joints
    shoulder, wrist = j[:, [16, 17]], j[:, [20, 21]]
    assert (wrist[..., 1] - shoulder[..., 1]).abs().max() < 0.01  # arms horizontal
    assert (wrist[..., 2] - shoulder[..., 2]).abs().max() < 0.01
    assert (wrist[:, 0, 0] - shoulder[:, 0, 0] > 0.4).all()  # left arm along +X
    assert (wrist[:, 1, 0] - shoulder[:, 1, 0] < -0.4).all()
    assert (j[:, LEFT, 0] > 0).all() and (j[:, RIGHT, 0] < 0).all()
    assert torch.allclose(j[:, LEFT, 0], -j[:, RIGHT, 0], atol=3e-3)  # anny is ~symmetric
    assert (j[:, 15, 1] > j[:, 12, 1]).all() and (j[:, 12, 1] > j[:, 0, 1]).all()  # head up
    assert (j[:, 0, [0, 2]].abs() < 1e-6).all()  # pelvis above the origin
    ankle_y = j[:, [7, 8], 1]
    assert ((ankle_y > 0.05) & (ankle_y < 0.1)).all()  # feet on y = 0
    assert (j[:, [10, 11], 2] > j[:, [7, 8], 2] + 0.08).all()  # feet point forward (+Z)
    v = table.rest_vertices()
    assert (v[..., 1].min(dim=1).values > -1e-3).all() and (v[..., 1].min(dim=1).values < 0.02).all()
    assert ((v[..., 1].max(dim=1).values - table.measurements[:, 1]).abs() < 0.01).all()


def test_measurements_from_joints_recover_the_table(table):
    # Tolerance: FIP's measurements are taken with a tape (~1 cm); the arm residual follows
    # body fat (BMI), which joints cannot see. Measured: height mean 2.7 / max 11.8 mm,
    # arm 5.8 / 20.1 mm, leg exact.
    est = shapes.measurements_from_joints(table.rest_joints, table.sex)
    err = (est - table.measurements).abs()
    assert torch.equal(est[:, 0], table.measurements[:, 0])
    assert err[:, 1].mean() < 0.005 and err[:, 1].max() < 0.02
    assert err[:, 2].mean() < 0.01 and err[:, 2].max() < 0.025
    assert err[:, 3].max() < 1e-5
    # The floor comes from the ankles: a raised, shifted skeleton measures the same.
    moved = shapes.measurements_from_joints(table.rest_joints[:50] + torch.tensor([0.3, 1.2, -2.0]),
                                            table.sex[:50])
    assert torch.allclose(moved, est[:50], atol=1e-5)
    # A known head top replaces the fitted offset.
    top = shapes.measurements_from_joints(table.rest_joints, table.sex, head_top=table.measurements[:, 1])
    assert (top[:, 1] - table.measurements[:, 1]).abs().max() < 0.01


def test_skeleton_h0_known_bones():
    gen = torch.Generator().manual_seed(0)
    bones = torch.randn(2, 24, 3, generator=gen)
    joints = [bones[:, 0]]
    for j in range(1, 24):
        joints.append(joints[PARENTS[j]] + bones[:, j])
    joints = torch.stack(joints, dim=1)
    h0 = shapes.skeleton_h0(joints)
    assert h0.shape == (2, 19, 3)
    assert torch.allclose(h0, bones[:, list(POSITION_JOINTS)], atol=1e-5)


def test_table_h0(table):
    h0 = table.h0
    assert h0.shape == (len(table), 19, 3)
    assert torch.allclose(h0[:, 0], table.rest_joints[:, 1] - table.rest_joints[:, 0])


def test_pose_vertices(table):
    assert table.has_mesh
    w = table.mesh_weights
    assert w.shape == (table.rest_vertices(0).shape[0], 24)
    assert (w >= 0).all() and torch.allclose(w.sum(1), torch.ones(len(w)), atol=1e-5)
    j, v = table.rest_joints[:3], table.rest_vertices(torch.arange(3))
    eye = torch.eye(3).expand(3, 24, 3, 3)
    assert torch.allclose(shapes.pose_vertices(j, v, w, eye), v, atol=1e-5)
    # A root rotation turns the whole body rigidly about the (moved) root.
    rot = eye.clone()
    rot[:, 0] = axis_angle_to_matrix(torch.tensor([0.0, 1.0, 0.0]))
    root = torch.tensor([1.0, 0.9, 2.0])
    posed = shapes.pose_vertices(j, v, w, rot, root_pos=root)
    expect = (v - j[:, :1]) @ rot[:, 0].transpose(-1, -2) + root
    assert torch.allclose(posed, expect, atol=1e-5)
    # Frames batch in front of the body.
    frames = eye[None].expand(5, 3, 24, 3, 3)
    assert shapes.pose_vertices(j, v, w, frames).shape == (5, 3, v.shape[1], 3)


def test_nearest_body_and_sample(table):
    idx = torch.tensor([0, 1, 7, 1234])
    got = shapes.nearest_body(table.measurements[idx], table)
    assert torch.allclose(table.measurements[got], table.measurements[idx])
    male = torch.tensor([0.0, 1.62, 0.45, 0.77])  # a woman's proportions, male sex
    assert table.sex[shapes.nearest_body(male)] == 0
    assert shapes.nearest_body(male).shape == ()
    g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    s = table.sample(64, g1)
    assert torch.equal(s, table.sample(64, g2)) and s.min() >= 0 and s.max() < len(table)


@pytest.mark.slow
def test_build_bodies_with_anny(tmp_path):
    pytest.importorskip("anny")
    from fip_bridge.train.bodies import build_bodies

    out = tmp_path / "b.npz"
    build_bodies(12, seed=1, out=out, progress=False)
    t = shapes.BodyTable.load(out)
    assert len(t) == 12 and t.sex.sum() == 6
    j = t.rest_joints
    assert (j[:, 20, 1] - j[:, 16, 1]).abs().max() < 1e-4 and (j[:, 20, 0] > 0.4).all()
    est = shapes.measurements_from_joints(j, t.sex)
    assert (est - t.measurements).abs().max() < 0.025
