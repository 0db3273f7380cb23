"""The canonical SMPL-24 skeleton: what identity local rotations mean, whatever the rig.

Identity local rotations are the SMPL T-pose: spine straight and vertical, head level and
facing forward, arms horizontal with palms down and thumbs forward (the forearm's neutral
turn: the palm faces the way the elbow's hinge axis points), legs straight, feet forward.
Model frame: Y up, the body's left +X, forward +Z.

A rig's reference pose says nothing about the body (each rig's zero pose has the twist and
tilt its author gave it), so every joint's T-pose frame is found from the body's geometry
over the whole clip instead. Labels stay rigid to the body: SMPL joint ``j`` rides on one
source bone ``rs`` as ``G_j(t) = G_rs(t) @ A_j^T`` with one constant ``A_j`` per clip and
joint, so the synthetic sensors follow the real segments; only how ``A_j`` is found is
defined here. Each rule names a target frame ``F_j(t)`` from two body vectors (a primary
axis, matched exactly, and a secondary one fixing the twist about it), each with a weight
per frame, and ``A_j^T`` is the rotation nearest ``sum_t w_t G_rs(t)^T F_j(t)``:

========================  =====================================  ==============================
joint                     primary axis (T-pose direction)        secondary, weighted by
========================  =====================================  ==============================
pelvis                    hip line, right -> left hip (+X)       world up (+Y), while upright
spine1/2/3, neck, head    world up (+Y)                          the hip line (spine1), hips and
                                                                 shoulders (spine2), shoulder
                                                                 line (above), while upright
collars                   collar -> shoulder bone                world up, while upright
upper arm, forearm        their bones (along +-X)                the elbow's hinge axis
                                                                 (upper x fore: -+Y), by sin^2
                                                                 of the elbow's bend past 25 deg
thigh, shank              their bones (down)                     the knee's hinge axis (thigh x
                                                                 shank: +X), the same
ankle, wrist              bone to the toe / hand point           the parent's frame (no twist
                                                                 on average)
toes, hands (leaves)      -                                      the parent's frame
========================  =====================================  ==============================

"Upright" weights frames where legs and trunk stand near vertical (a person standing or
walking holds pelvis, trunk and head level on average). A hinge is only seen while it bends,
so straight-limb frames weigh nothing. Fallbacks, reported per clip by ``fip-bridge motion
check``: a rule with too little weight (a clip that never stands, an arm that never bends)
or a point the rig lacks takes its twist from the parent's frame (the joint's average local
twist is zero); the pelvis, having no parent, then takes the hips-to-neck line as up.
"""

from __future__ import annotations

import math

import torch

from ..body import joints as J
from ..body import rotations as R

Tensor = torch.Tensor
_X, _Y, _Z = torch.eye(3, dtype=torch.float64)
MIN_WEIGHT = 5.0     # frame-weights a rule needs (5 fully upright frames; ~10 at a 60 deg bend)
MIN_BEND = math.radians(25)   # a hinge's axis counts from this bend on
_IX = J.JOINT_INDEX


def _unit(v: Tensor) -> Tensor:
    return v / v.norm(dim=-1, keepdim=True).clamp_min(1e-9)


def _frame(d: Tensor, v: Tensor) -> Tensor:
    """(..., 3, 3) orthonormal frames with columns (d, v orthogonalised, d x v)."""
    e1 = _unit(d)
    e2 = _unit(v - (v * e1).sum(-1, keepdim=True) * e1)
    return torch.stack((e1, e2, torch.cross(e1, e2, dim=-1)), dim=-1)


def _two_axis(d: Tensor, v: Tensor, d_c: Tensor, v_c: Tensor) -> Tensor:
    """The rotation taking the T-pose pair (d_c, v_c) onto the measured (d, v)."""
    return _frame(d, v) @ _frame(d_c, v_c).transpose(-1, -2)


def uprightness(p: Tensor) -> Tensor:
    """(T,) in [0, 1]: 1 where both legs (hip -> ankle) and the trunk (hips -> neck) stand
    within ~20 deg of vertical, 0 beyond ~32 deg."""
    mid = (p[:, _IX["L_hip"]] + p[:, _IX["R_hip"]]) / 2
    legs = (_unit(p[:, [_IX["L_ankle"], _IX["R_ankle"]]] - p[:, [_IX["L_hip"], _IX["R_hip"]]])
            @ -_Y).mean(-1)
    trunk = _unit(p[:, _IX["neck"]] - mid) @ _Y
    c = torch.minimum(legs, trunk)
    return (((c - 0.85) / 0.09).clamp(0, 1) ** 2).nan_to_num(0.0)


def canonical_frames(glob_rs: Tensor, p: Tensor, canon: Tensor) -> tuple[Tensor, list[str]]:
    """Per SMPL joint the constant ``A_j`` (24, 3, 3) and the joints that fell back.

    ``glob_rs (T, 24, 3, 3)``: each SMPL joint's source bone's global rotation; ``p (T, 24,
    3)``: SMPL joint positions (NaN where the rig has no point); both in a Y-up world.
    ``canon (24, 3)``: the canonical T-pose joints.
    """
    T = glob_rs.shape[0]
    glob = torch.empty_like(glob_rs)          # G_j(t) = G_rs(t) A_j^T, parents first
    a = torch.empty(24, 3, 3, dtype=glob_rs.dtype)
    fallback: list[str] = []
    up = _Y.expand(T, 3)
    upright = uprightness(p)
    have = ~torch.isnan(p).any(-1).any(0)      # (24,) the rig has this point

    def fit(j: int, target: Tensor, w: Tensor, need: float = MIN_WEIGHT) -> bool:
        w = w.nan_to_num(0.0)
        if float(w.sum()) < need:
            return False
        m = (w[:, None, None] * glob_rs[:, j].transpose(-1, -2) @ target.nan_to_num(0.0)).sum(0)
        a[j] = R.orthonormalize(m).transpose(-1, -2)
        return True

    def bone(j: int, k: int) -> tuple[Tensor, Tensor]:
        return p[:, k] - p[:, j], (canon[k] - canon[j]).expand(T, 3)

    def hinge(top: int, mid: int, low: int, flex: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """The hinge axis at ``mid`` (measured, T-pose) and its weight: sin^2 of the bend
        beyond ``MIN_BEND`` (a near-straight limb's cross product is the carrying angle,
        hyperextension or noise, and may point anywhere)."""
        n = torch.cross(_unit(p[:, mid] - p[:, top]), _unit(p[:, low] - p[:, mid]), dim=-1)
        n_c = _unit(torch.cross(canon[mid] - canon[top], flex, dim=-1)).expand(T, 3)
        return n, n_c, ((n * n).sum(-1) - math.sin(MIN_BEND) ** 2).clamp_min(0.0)

    lateral = {"hips": p[:, _IX["L_hip"]] - p[:, _IX["R_hip"]],
               "shoulders": p[:, _IX["L_shoulder"]] - p[:, _IX["R_shoulder"]]}
    lateral["both"] = _unit(lateral["hips"]) + _unit(lateral["shoulders"])
    torso = {3: "hips", 6: "both", 9: "shoulders", 12: "shoulders", 15: "shoulders",
             13: "shoulders", 14: "shoulders"}

    for j in range(24):
        par = J.PARENTS[j]
        kids = [k for k in J.children(j) if have[k]]
        ok = False
        if j == 0:
            d, d_c = bone(_IX["R_hip"], _IX["L_hip"])
            ok = fit(j, _two_axis(d, up, d_c, up), upright)
            if not ok:   # never upright: the trunk's line is up
                mid = (p[:, _IX["L_hip"]] + p[:, _IX["R_hip"]]) / 2
                mid_c = (canon[_IX["L_hip"]] + canon[_IX["R_hip"]]) / 2
                v, v_c = p[:, _IX["neck"]] - mid, (canon[_IX["neck"]] - mid_c).expand(T, 3)
                fit(j, _two_axis(d, v, d_c, v_c), torch.ones(T, dtype=p.dtype), need=0.0)
                fallback.append(J.JOINT_NAMES[j])
                ok = True
        elif j in torso:
            side = lateral[torso[j]]
            ok = fit(j, _two_axis(up, side, up, _X.expand(T, 3)), upright)
        elif j in (16, 17, 18, 19, 1, 2, 4, 5):
            arm = j >= 16
            top = j if j in (16, 17, 1, 2) else par
            mid = J.children(top)[0]
            low = J.children(mid)[0]
            if have[top] and have[mid] and have[low]:
                n, n_c, w = hinge(top, mid, low, _Z if arm else -_Z)
                d, d_c = bone(j, J.children(j)[0])
                ok = fit(j, _two_axis(d, n, d_c, n_c), w)
        if ok:
            glob[:, j] = glob_rs[:, j] @ a[j].transpose(-1, -2)
            continue
        # the parent's frame: the joint's local twist (or, for leaves, its whole local
        # rotation) is zero on average over the clip
        if j not in J.IGNORED_JOINTS:   # ankles, wrists, leaves: the parent's frame is their rule
            fallback.append(J.JOINT_NAMES[j])
        gp = glob[:, par]
        if kids:
            d, d_c = bone(j, kids[0])
            ref = _unit(torch.cross(d_c[0], _Z if j < 16 or j in (20, 21) else _Y, dim=-1))
            if j in (7, 8):
                ref = _X
            target = _two_axis(d, gp @ ref, d_c, ref.expand(T, 3))
        else:
            target = gp
        fit(j, target, torch.ones(T, dtype=p.dtype), need=0.0)   # however short the clip
        glob[:, j] = glob_rs[:, j] @ a[j].transpose(-1, -2)
    return a, fallback
