"""Forward kinematics, global/local conversion and coordinate frames."""

import math

import torch

from fip_bridge.body import frames, joints, kinematics as K, rotations as R


def random_local(n, j=24, seed=0):
    g = torch.Generator().manual_seed(seed)
    return R.axis_angle_to_matrix(torch.randn(n, j, 3, generator=g, dtype=torch.float64))


def tpose(seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(24, 3, generator=g, dtype=torch.float64) * 0.3


def test_global_local_round_trip():
    loc = random_local(5)
    glob = K.local_to_global(loc)
    assert torch.allclose(K.global_to_local(glob), loc, atol=1e-10)
    # the chain rule on one branch: pelvis -> L_hip -> L_knee
    assert torch.allclose(glob[:, 4], loc[:, 0] @ loc[:, 1] @ loc[:, 4], atol=1e-12)


def test_identity_pose_returns_rest_joints_and_bone_lengths_are_kept():
    rest = tpose()
    eye = torch.eye(3, dtype=torch.float64).expand(24, 3, 3)
    _, pos = K.forward_kinematics(eye, rest)
    assert torch.allclose(pos, rest, atol=1e-12)
    _, pos = K.forward_kinematics(random_local(7), rest, root_pos=torch.zeros(7, 3, dtype=torch.float64))
    off = K.rest_offsets(rest)[1:].norm(dim=-1)
    par = torch.tensor(joints.PARENTS[1:])
    posed = (pos[:, 1:] - pos[:, par]).norm(dim=-1)
    assert torch.allclose(posed, off.expand_as(posed), atol=1e-10)


def test_known_elbow_bend():
    # arm along +X; bending the left elbow 90 deg about +Y sends the forearm to -Z
    rest = torch.zeros(24, 3, dtype=torch.float64)
    rest[18] = torch.tensor([0.5, 0.0, 0.0])
    rest[20] = torch.tensor([0.75, 0.0, 0.0])
    for j in (13, 16):
        rest[j] = rest[18] * (0.2 if j == 13 else 0.4)
    loc = torch.eye(3, dtype=torch.float64).repeat(24, 1, 1)
    loc[18] = R.axis_angle_to_matrix(torch.tensor([0.0, math.pi / 2, 0.0], dtype=torch.float64))
    _, pos = K.forward_kinematics(loc, rest)
    assert torch.allclose(pos[20], torch.tensor([0.5, 0.0, -0.25], dtype=torch.float64), atol=1e-12)


def test_fk_from_global_matches_fk_from_local_and_is_differentiable():
    loc = random_local(3).requires_grad_(True)
    rest = tpose()
    g1, p1 = K.forward_kinematics(loc, rest)
    g2, p2 = K.forward_kinematics(g1, rest, rotations_are_global=True)
    assert torch.allclose(p1, p2) and torch.allclose(g1, g2)
    p1.sum().backward()
    assert torch.isfinite(loc.grad).all()


def test_unity_conversion_is_a_consistent_mirror():
    q = R.quat_normalize(torch.tensor([0.9, 0.1, -0.3, 0.2], dtype=torch.float64))
    v = torch.tensor([0.3, -0.7, 0.5], dtype=torch.float64)
    # rotating then converting == converting then rotating, for vectors and matrices
    uq, uv = frames.model_to_unity_quat(q), frames.model_to_unity_position(v)
    assert torch.allclose(frames.model_to_unity_position(R.quat_rotate(q, v)), R.quat_rotate(uq, uv))
    assert torch.allclose(R.quat_to_matrix(uq), frames.model_to_unity_matrix(R.quat_to_matrix(q)))
    # the subject's left (+X in the model) is Unity's -X; up and forward are kept
    assert torch.equal(frames.model_to_unity_position(torch.tensor([1.0, 2.0, 3.0])),
                       torch.tensor([-1.0, 2.0, 3.0]))
    assert torch.allclose(frames.unity_to_model_quat(uq), q)


def test_anny_and_zup_bases_are_rotations():
    for b in (frames.ANNY_TO_MODEL, frames.ZUP_TO_YUP):
        assert torch.allclose(b @ b.T, torch.eye(3)) and torch.det(b) > 0
    # anny's up (+Z) becomes +Y; its facing direction (-Y) becomes +Z
    assert torch.equal(frames.change_basis_points(frames.ANNY_TO_MODEL, torch.tensor([0.0, 0, 1])),
                       torch.tensor([0.0, 1, 0]))
    assert torch.equal(frames.change_basis_points(frames.ANNY_TO_MODEL, torch.tensor([0.0, -1, 0])),
                       torch.tensor([0.0, 0, 1]))


def test_joint_tables_are_consistent():
    assert len(joints.JOINT_NAMES) == len(joints.PARENTS) == 24
    assert all(joints.PARENTS[j] < j for j in range(1, 24))
    assert len(joints.REGRESSED_JOINTS) == 15 and len(joints.POSITION_JOINTS) == 19
    assert set(joints.UPPER_POSITION_JOINTS) | set(joints.LOWER_POSITION_JOINTS) == set(joints.POSITION_JOINTS)
    assert set(joints.REGRESSED_JOINTS).isdisjoint(joints.IGNORED_JOINTS)
    assert set(joints.LEAF_JOINTS) <= set(joints.POSITION_JOINTS)
    # sensors sit on segments whose distal joint is the leaf they carry
    for seg, dist in zip(joints.SENSOR_SEGMENT[:5], joints.SENSOR_DISTAL[:5]):
        assert dist == seg or joints.PARENTS[dist] == seg
    assert joints.SENSOR_DISTAL[:5] == joints.LEAF_JOINTS
