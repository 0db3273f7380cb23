"""Rotation conversions: round trips and agreement between representations."""

import math

import torch
from hypothesis import given, settings, strategies as st

from fip_bridge.body import rotations as R

finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
quats = st.tuples(finite, finite, finite, finite).filter(
    lambda q: sum(c * c for c in q) > 1e-3)


def as_q(q):
    return R.quat_normalize(torch.tensor(q, dtype=torch.float64))


def same_rotation(a, b, tol=1e-9):
    # q and -q are one rotation: compare up to sign
    return torch.allclose(a, b, atol=tol) or torch.allclose(a, -b, atol=tol)


@settings(max_examples=300, deadline=None)
@given(quats)
def test_quat_matrix_round_trip(q):
    q = as_q(q)
    m = R.quat_to_matrix(q)
    assert torch.allclose(m @ m.T, torch.eye(3, dtype=m.dtype), atol=1e-9)
    assert abs(torch.det(m).item() - 1.0) < 1e-9
    assert same_rotation(R.matrix_to_quat(m), q, 1e-7)


@settings(max_examples=300, deadline=None)
@given(quats)
def test_axis_angle_and_6d_round_trip(q):
    q = as_q(q)
    m = R.quat_to_matrix(q)
    assert torch.allclose(R.axis_angle_to_matrix(R.quat_to_axis_angle(q)), m, atol=1e-7)
    assert torch.allclose(R.r6d_to_matrix(R.matrix_to_r6d(m)), m, atol=1e-9)
    assert torch.equal(R.xyzw_to_wxyz(R.wxyz_to_xyzw(q)), q)


@settings(max_examples=200, deadline=None)
@given(quats, quats, st.tuples(finite, finite, finite))
def test_product_and_rotate_agree_with_matrices(a, b, v):
    a, b, v = as_q(a), as_q(b), torch.tensor(v, dtype=torch.float64)
    ab = R.quat_to_matrix(R.quat_mul(a, b))
    assert torch.allclose(ab, R.quat_to_matrix(a) @ R.quat_to_matrix(b), atol=1e-9)
    assert torch.allclose(R.quat_rotate(a, v), R.quat_to_matrix(a) @ v, atol=1e-9)
    assert torch.allclose(R.quat_mul(a, R.quat_conjugate(a)),
                          torch.tensor([1.0, 0, 0, 0], dtype=torch.float64), atol=1e-9)


def test_known_values():
    # 90 degrees about +Z takes +X to +Y (right-handed, column vectors)
    m = R.axis_angle_to_matrix(torch.tensor([0.0, 0.0, math.pi / 2]))
    assert torch.allclose(m @ torch.tensor([1.0, 0, 0]), torch.tensor([0.0, 1, 0]), atol=1e-6)
    q = R.matrix_to_quat(m)
    assert torch.allclose(q, torch.tensor([math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)]),
                          atol=1e-6)
    # BVH order: "ZXY" means Rz @ Rx @ Ry
    ang = torch.tensor([30.0, 40.0, 50.0])
    e = R.euler_to_matrix(ang, "ZXY")
    rz = R.axis_angle_to_matrix(torch.tensor([0, 0, math.radians(30)]))
    rx = R.axis_angle_to_matrix(torch.tensor([math.radians(40), 0, 0]))
    ry = R.axis_angle_to_matrix(torch.tensor([0, math.radians(50), 0]))
    assert torch.allclose(e, rz @ rx @ ry, atol=1e-6)
    # 180-degree rotations are where naive matrix->quat fails
    for axis in torch.eye(3):
        m = R.axis_angle_to_matrix(axis * math.pi)
        assert torch.allclose(R.quat_to_matrix(R.matrix_to_quat(m)), m, atol=1e-6)
        assert abs(R.rotation_angle(m).item() - math.pi) < 1e-3


def test_slerp_endpoints_and_midpoint():
    a = R.axis_angle_to_quat(torch.tensor([0.0, 0.0, 0.0]))
    b = R.axis_angle_to_quat(torch.tensor([0.0, 1.0, 0.0]))
    assert torch.allclose(R.quat_slerp(a, b, 0.0), a, atol=1e-6)
    assert torch.allclose(R.quat_slerp(a, b, 1.0), b, atol=1e-6)
    mid = R.quat_slerp(a, b, 0.5)
    assert torch.allclose(R.quat_to_axis_angle(mid), torch.tensor([0.0, 0.5, 0.0]), atol=1e-6)
    # the shorter arc even when b is given as -b
    assert torch.allclose(R.quat_slerp(a, -b, 0.5).abs(), mid.abs(), atol=1e-6)


@settings(max_examples=100, deadline=None)
@given(st.tuples(finite, finite, finite), st.tuples(finite, finite, finite))
def test_rotation_between(u, v):
    u, v = torch.tensor(u, dtype=torch.float64), torch.tensor(v, dtype=torch.float64)
    if u.norm() < 1e-2 or v.norm() < 1e-2:
        return
    m = R.rotation_between(u, v)
    assert torch.allclose(m @ (u / u.norm()), v / v.norm(), atol=1e-6)


def test_orthonormalize_fixes_noise_and_gradients_are_finite():
    m = R.axis_angle_to_matrix(torch.tensor([0.3, -0.2, 0.9])) + 0.01 * torch.randn(3, 3)
    o = R.orthonormalize(m)
    assert torch.allclose(o @ o.T, torch.eye(3), atol=1e-5) and torch.det(o) > 0
    aa = torch.zeros(3, requires_grad=True)
    R.axis_angle_to_matrix(aa).sum().backward()
    assert torch.isfinite(aa.grad).all()
