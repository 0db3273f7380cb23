"""Rotation representations and conversions, batched over leading dimensions (torch).

The one convention used everywhere in fip-bridge:

- A rotation matrix ``R`` acts on column vectors, ``v_parent = R @ v_child``; a joint's
  global rotation maps its local frame to the world frame.
- Quaternions are ``(w, x, y, z)`` (scalar first) unless a function name says ``xyzw``;
  ``q`` and ``-q`` are the same rotation and conversions return ``w >= 0``.
- Axis-angle is the rotation vector ``axis * angle`` (radians).
- 6D is the first two columns of the matrix, ``[R[:, 0], R[:, 1]]`` concatenated
  (Zhou et al.); decoding re-orthonormalises with Gram-Schmidt.
- Euler angles follow BVH: an ``order`` such as ``"ZXY"`` means ``R = Rz @ Rx @ Ry``
  (intrinsic rotations applied in the listed order).
"""

from __future__ import annotations

import numpy as np
import torch

Tensor = torch.Tensor
_EPS = 1e-8


# -- quaternions -------------------------------------------------------------------------

def quat_normalize(q: Tensor) -> Tensor:
    return q / q.norm(dim=-1, keepdim=True).clamp_min(_EPS)


def quat_canonical(q: Tensor) -> Tensor:
    """The hemisphere representative with ``w >= 0``."""
    return torch.where(q[..., :1] < 0, -q, q)


def quat_mul(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product ``a * b`` (apply ``b`` first, then ``a``)."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack((
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ), dim=-1)


def quat_conjugate(q: Tensor) -> Tensor:
    return q * q.new_tensor([1.0, -1.0, -1.0, -1.0])


def quat_rotate(q: Tensor, v: Tensor) -> Tensor:
    """Rotate vectors ``v`` (..., 3) by unit quaternions ``q`` (..., 4)."""
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * torch.cross(u, v, dim=-1)
    return v + w * t + torch.cross(u, t, dim=-1)


def wxyz_to_xyzw(q: Tensor) -> Tensor:
    return torch.cat((q[..., 1:], q[..., :1]), dim=-1)


def xyzw_to_wxyz(q: Tensor) -> Tensor:
    return torch.cat((q[..., 3:], q[..., :3]), dim=-1)


def quat_to_matrix(q: Tensor) -> Tensor:
    """One outer product and one matmul (a compact graph when exported); dividing by
    ``|q|^2`` stands for normalising ``q`` first."""
    quad = torch.as_tensor(_QUAD, dtype=q.dtype, device=q.device)
    r = (q[..., :, None] * q[..., None, :]).flatten(-2) @ quad
    return (r / (q * q).sum(-1, keepdim=True).clamp_min(_EPS)).unflatten(-1, (3, 3))


def matrix_to_quat(m: Tensor) -> Tensor:
    """Robust for every rotation: the largest of the four pivots (``4 w^2 .. 4 z^2``, all
    from one matmul), whose row of the pivot table is ``4 q_k q``; ``w >= 0``."""
    pm = torch.as_tensor(_PIVOT_M, dtype=m.dtype, device=m.device)
    v = m.flatten(-2) @ pm + torch.as_tensor(_PIVOT_C, dtype=m.dtype, device=m.device)
    rows = torch.as_tensor(_PIVOT_ROWS, device=m.device)[v[..., :4].argmax(-1)]
    q = torch.gather(v, -1, rows)
    q = q / (q * q).sum(-1, keepdim=True).sqrt().clamp_min(_EPS)
    return torch.where(q[..., :1] < 0, -q, q)


# -- the conversion tables (torch and numpy share them), and numpy twins for the server's
# -- per-frame path (a few microseconds per call where torch spends tens on op overhead)

def _quadratic_form() -> np.ndarray:
    """(16, 9): a rotation matrix's entries as quadratic forms of (w, x, y, z), homogeneous
    so that ``(q q^T).flat @ Q / |q|^2`` is the rotation of any non-zero ``q``."""
    w, x, y, z = range(4)
    terms = [{(w, w): 1, (x, x): 1, (y, y): -1, (z, z): -1}, {(x, y): 2, (w, z): -2}, {(x, z): 2, (w, y): 2},
             {(x, y): 2, (w, z): 2}, {(w, w): 1, (x, x): -1, (y, y): 1, (z, z): -1}, {(y, z): 2, (w, x): -2},
             {(x, z): 2, (w, y): -2}, {(y, z): 2, (w, x): 2}, {(w, w): 1, (x, x): -1, (y, y): -1, (z, z): 1}]
    out = np.zeros((16, 9))
    for col, t in enumerate(terms):
        for (a, b), c in t.items():
            out[4 * a + b, col] = c
    return out


_QUAD = _quadratic_form()


def quat_to_matrix_np(q: np.ndarray) -> np.ndarray:
    """:func:`quat_to_matrix` on numpy arrays (any float dtype, kept): one outer product and
    one matmul; dividing by ``|q|^2`` stands for normalising ``q`` first."""
    f = q.reshape(-1, 4)
    r = (f[:, :, None] * f[:, None, :]).reshape(-1, 16) @ _QUAD.astype(f.dtype)
    r /= (f * f).sum(-1, keepdims=True)
    return r.reshape(q.shape[:-1] + (3, 3))


def _quat_pivots() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``V = m.flat @ M + c``: ``V[:4]`` = 4 w^2, 4 x^2, 4 y^2, 4 z^2 and ``V[4:]`` the six
    off-diagonal sums and differences; ``ROWS[k]`` picks ``4 q_k q`` out of ``V``."""
    m = np.zeros((9, 10))
    m[[0, 4, 8], :4] = [[1, 1, -1, -1], [1, -1, 1, -1], [1, -1, -1, 1]]
    for col, (i, j, sign) in enumerate(((7, 5, -1), (2, 6, -1), (3, 1, -1),     # a b c
                                        (1, 3, 1), (2, 6, 1), (5, 7, 1)), 4):   # d e g
        m[i, col], m[j, col] = 1, sign
    rows = np.array([[0, 4, 5, 6], [4, 1, 7, 8], [5, 7, 2, 9], [6, 8, 9, 3]])
    return m, np.r_[np.ones(4), np.zeros(6)], rows


_PIVOT_M, _PIVOT_C, _PIVOT_ROWS = _quat_pivots()


def matrix_to_quat_np(m: np.ndarray) -> np.ndarray:
    """:func:`matrix_to_quat` on numpy arrays: the largest of the four pivots, ``w >= 0``
    (the pivot terms of all matrices are one matmul; row k of the pivot table is 4 q_k q)."""
    f = m.reshape(-1, 9)
    v = f @ _PIVOT_M.astype(f.dtype) + _PIVOT_C.astype(f.dtype)
    best = v[:, :4].argmax(1)
    q = v[np.arange(len(v))[:, None], _PIVOT_ROWS[best]]
    q = q / np.maximum(np.sqrt((q * q).sum(-1, keepdims=True)), _EPS)
    return np.where(q[:, :1] < 0, -q, q).reshape(m.shape[:-2] + (4,))

def quat_slerp(a: Tensor, b: Tensor, t: Tensor | float) -> Tensor:
    """Spherical interpolation along the shorter arc; ``t`` broadcasts against ``a[..., :1]``."""
    t = torch.as_tensor(t, dtype=a.dtype, device=a.device)
    if t.dim() < a.dim():
        t = t.reshape(t.shape + (1,) * (a.dim() - t.dim()))
    dot = (a * b).sum(-1, keepdim=True)
    b = torch.where(dot < 0, -b, b)
    dot = dot.abs().clamp(max=1.0)
    theta = torch.acos(dot)
    sin = torch.sin(theta)
    near = sin < 1e-6  # nearly identical: linear interpolation is exact enough
    wa = torch.where(near, 1 - t, torch.sin((1 - t) * theta) / sin.clamp_min(1e-12))
    wb = torch.where(near, t, torch.sin(t * theta) / sin.clamp_min(1e-12))
    return quat_normalize(wa * a + wb * b)


# -- axis-angle --------------------------------------------------------------------------

def axis_angle_to_quat(aa: Tensor) -> Tensor:
    angle = aa.norm(dim=-1, keepdim=True)
    half = 0.5 * angle
    # sin(x/2)/x, with its Taylor series near zero so the gradient stays finite
    small = angle < 1e-4
    k = torch.where(small, 0.5 - angle ** 2 / 48.0, torch.sin(half) / angle.clamp_min(1e-12))
    return torch.cat((torch.cos(half), aa * k), dim=-1)


def quat_to_axis_angle(q: Tensor) -> Tensor:
    q = quat_canonical(quat_normalize(q))
    s = q[..., 1:].norm(dim=-1, keepdim=True)
    angle = 2.0 * torch.atan2(s, q[..., :1])
    k = torch.where(s < 1e-6, 2.0 / q[..., :1].clamp_min(_EPS), angle / s.clamp_min(1e-12))
    return q[..., 1:] * k


def axis_angle_to_matrix(aa: Tensor) -> Tensor:
    return quat_to_matrix(axis_angle_to_quat(aa))


def matrix_to_axis_angle(m: Tensor) -> Tensor:
    return quat_to_axis_angle(matrix_to_quat(m))


# -- 6D ----------------------------------------------------------------------------------

def matrix_to_r6d(m: Tensor) -> Tensor:
    return torch.cat((m[..., :, 0], m[..., :, 1]), dim=-1)


def r6d_to_matrix(r6: Tensor) -> Tensor:
    a, b = r6[..., :3], r6[..., 3:]
    x = a / a.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    b = b - (x * b).sum(-1, keepdim=True) * x
    y = b / b.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    z = torch.cross(x, y, dim=-1)
    return torch.stack((x, y, z), dim=-1)


# -- Euler (BVH / ASF channel order) -----------------------------------------------------

def _axis_matrix(axis: str, angle: Tensor) -> Tensor:
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(angle), torch.zeros_like(angle)
    rows = {
        "X": (one, zero, zero, zero, c, -s, zero, s, c),
        "Y": (c, zero, s, zero, one, zero, -s, zero, c),
        "Z": (c, -s, zero, s, c, zero, zero, zero, one),
    }[axis]
    return torch.stack(rows, dim=-1).reshape(angle.shape + (3, 3))


def euler_to_matrix(angles: Tensor, order: str, degrees: bool = True) -> Tensor:
    """``angles[..., i]`` is the rotation about ``order[i]``; ``R = R_0 @ R_1 @ R_2``."""
    order = order.upper()
    if len(order) != angles.shape[-1] or set(order) - set("XYZ"):
        raise ValueError(f"bad Euler order {order!r} for {angles.shape[-1]} angles")
    if degrees:
        angles = torch.deg2rad(angles)
    out = _axis_matrix(order[0], angles[..., 0])
    for i in range(1, len(order)):
        out = out @ _axis_matrix(order[i], angles[..., i])
    return out


# -- matrices ----------------------------------------------------------------------------

def orthonormalize(m: Tensor) -> Tensor:
    """The nearest rotation matrix (SVD), fixing a reflection if one appears."""
    u, _, vh = torch.linalg.svd(m)
    d = torch.det(u @ vh)
    u = torch.cat((u[..., :2], u[..., 2:] * d[..., None, None]), dim=-1)
    return u @ vh


def rotation_angle(a: Tensor, b: Tensor | None = None) -> Tensor:
    """Geodesic angle (radians) of ``a`` or between ``a`` and ``b`` (matrices)."""
    rel = a if b is None else a.transpose(-1, -2) @ b
    cos = (rel.diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0) / 2.0
    return torch.acos(cos.clamp(-1.0, 1.0))


def rotation_between(u: Tensor, v: Tensor) -> Tensor:
    """The smallest rotation matrix taking direction ``u`` to direction ``v``."""
    u = u / u.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    v = v / v.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    w = 1.0 + (u * v).sum(-1, keepdim=True)
    axis = torch.cross(u, v, dim=-1)
    # antiparallel: rotate by pi about any axis perpendicular to u
    ortho = torch.cross(u, u.new_tensor([1.0, 0.0, 0.0]).expand_as(u), dim=-1)
    ortho = torch.where(ortho.norm(dim=-1, keepdim=True) < 1e-6,
                        torch.cross(u, u.new_tensor([0.0, 1.0, 0.0]).expand_as(u), dim=-1), ortho)
    anti = w < 1e-6
    q = torch.where(anti, torch.cat((torch.zeros_like(w), ortho), -1), torch.cat((w, axis), -1))
    return quat_to_matrix(quat_normalize(q))
