"""Resampling retargeted clips to the model rate (60 Hz).

Integer multiples of the target rate are subsampled (120 Hz -> every 2nd frame, as the
peers do); any other rate is interpolated: slerp for rotations, linear for the root.
"""

from __future__ import annotations

import dataclasses
import math

import torch

from ..body import rotations as R
from ..body.kinematics import forward_kinematics
from .retarget import Retargeted

MODEL_FPS = 60.0


def resample(clip: Retargeted, fps: float = MODEL_FPS) -> Retargeted:
    if clip.fps <= 0:
        raise ValueError(f"{clip.name}: frame rate must be positive, got {clip.fps}")
    ratio = clip.fps / fps
    n = clip.local_rot.shape[0]
    if abs(ratio - round(ratio)) < 1e-3 and round(ratio) >= 1:
        step = int(round(ratio))
        return dataclasses.replace(clip, local_rot=clip.local_rot[::step],
                                   root_pos=clip.root_pos[::step], fps=fps)
    count = int(math.floor((n - 1) / ratio + 1e-6)) + 1
    t = torch.arange(count, dtype=torch.float64) * ratio
    i0 = t.floor().long().clamp(max=n - 1)
    i1 = (i0 + 1).clamp(max=n - 1)
    w = (t - i0).to(clip.root_pos.dtype)
    q = R.matrix_to_quat(clip.local_rot)
    qs = R.quat_slerp(q[i0], q[i1], w[:, None])
    root = torch.lerp(clip.root_pos[i0], clip.root_pos[i1], w[:, None])
    return dataclasses.replace(clip, local_rot=R.quat_to_matrix(qs), root_pos=root, fps=fps)


MAX_JOINT_SPEED = 25.0  # m/s: faster than any human joint (a pitcher's hand peaks near 20)
EDGE_SECONDS = 0.5      # where conversions blend in from (or out to) a bind pose


def trim_glitches(clip: Retargeted, max_speed: float = MAX_JOINT_SPEED) -> Retargeted:
    """Cut what is not human motion: teleports anywhere, and the fast blend from a bind pose
    that some exports put at a clip's start or end (the CMU BVH conversion ramps from a
    T-pose over its first few frames at ~20 m/s). Either would become an acceleration
    spike of hundreds of m/s^2. Keeps the longest clean run.
    """
    _, pos = forward_kinematics(clip.local_rot.double(), clip.rest_joints.double(),
                                clip.root_pos.double())
    vel = (pos[1:] - pos[:-1]) * clip.fps
    speed = vel.norm(dim=-1).amax(dim=-1)  # fastest joint per step
    bad = speed > max_speed
    # near the edges, also speeds or speed changes far beyond this clip's own (conversions
    # ramp in from a bind pose, or freeze the last frames)
    edge = int(EDGE_SECONDS * clip.fps)
    if len(speed) > 4 * edge:
        accel = torch.cat(((vel[1:] - vel[:-1]).norm(dim=-1).amax(dim=-1) * clip.fps, speed[:1] * 0))
        for x in (speed, accel):
            limit = 2.0 * torch.quantile(x[edge:-edge], 0.99)
            bad[:edge] |= x[:edge] > limit
            bad[-edge:] |= x[-edge:] > limit
    cuts = [0] + [int(i) + 1 for i in torch.nonzero(bad).flatten()] + [len(pos)]
    a, b = max(zip(cuts[:-1], cuts[1:]), key=lambda ab: ab[1] - ab[0])
    settle = int(0.1 * clip.fps)  # a blend's slow tail still reads as a spike
    if a > 0:
        a = min(a + settle, b - 1)
    if b < len(pos):
        b = max(b - settle, a + 1)
    if (a, b) == (0, len(pos)):
        return clip
    return dataclasses.replace(clip, local_rot=clip.local_rot[a:b], root_pos=clip.root_pos[a:b],
                               meta=dict(clip.meta, trimmed=[a, b]))
