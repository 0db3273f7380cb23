"""Causal gait-based root translation: keep the stance foot where it is.

FIP predicts the pose relative to the root; where the root is in the world it does not
say. TransPose's rule (``shared/docs/fip-reference.md``, Gait-based root translation): the
foot on the ground does not move, so the root moves by minus that foot's root-relative
displacement. TransPose decides contact with a network and five future frames; this is a
causal version with a hand-made contact estimate, per foot, from the current and past
frames only:

- estimated horizontal world speed of the foot: its root-relative displacement this
  frame plus the root's displacement last frame (the stance foot's is about zero by
  construction, which carries the choice from frame to frame until the other foot
  lands), smoothed (EMA weight ``speed_smoothing`` on the past) so prediction jitter
  does not read as motion;
- height over the lower foot (a swinging foot is lifted);
- the ankle (shank) sensor's acceleration magnitude when given: a planted shank is quiet
  (p90 2.3 m/s^2 planted, p10 3.6 swinging in this project's data).

Each is a soft step ``1 / (1 + (x / x0)^4)`` (about 1 below ``x0``, 0.5 at it, falling
fast above) and the contact probability is their product. The more likely foot gives
``v1``, with hysteresis: the other foot must be ``switch_margin`` more likely (a planted
foot's position errors telescope over its stance; every switch adds them up). When the
confidence is low, ``v1`` is blended (TransPose's weights; their ``v2`` is a learned
velocity) with ``v2``, the probability-weighted mean of both feet's estimates (double
support, an unsure choice). Coasting on the last velocity through flight phases was
tried and dropped: the foot speeds are estimated with the root's own velocity, so a wrong
velocity kept itself alive (a standing body slid off after a burst of jitter), and
held-out runs drifted no less.

Measured on the ground truth of the held-out clips (``fip_bridge.train.translation_eval``):
walking-pace clips end about 10% of the distance walked off, near the 8% of an oracle that
knows which ankle is planted (the ankle rolls forward over a planted foot); running and
sprinting drift about 40% (short stances, flight phases: TransPose's learned velocity is
what covers those).

Floor: the lowest ankle never goes below ``ankle_height`` above the floor (y = 0), and it
relaxes towards that height (``floor_pull`` per frame, a third of a second at 60 Hz), so
noise in the stance foot's height cannot random-walk the body up off the ground (the
clamp alone would rectify it upwards). The price: jumps are damped and stairs flattened.
The first frame puts the lowest ankle on the floor at the origin. All maths is numpy
float64 on a handful of vectors.
"""

from __future__ import annotations

import numpy as np

from ..body.joints import POSITION_JOINTS
from ..body.shapes import ANKLE_HEIGHT

_ANKLES_24 = (7, 8)
_ANKLES_19 = (POSITION_JOINTS.index(7), POSITION_JOINTS.index(8))
# Skeleton rows (FIP's h0, POSITION_JOINTS order) on the left leg: hip, knee, ankle offsets.
_LEFT_LEG_19 = (POSITION_JOINTS.index(1), POSITION_JOINTS.index(4), POSITION_JOINTS.index(7))
DEFAULT_LEG = 0.8  # metres hip to ankle, when no body is given


def leg_length(rest) -> float:
    """Hip-to-ankle length (m) from rest joints (24, 3) or a skeleton h0 (19, 3) / (57,)."""
    r = np.asarray(rest, dtype=np.float64)
    if r.shape == (24, 3):
        return float(np.linalg.norm(r[4] - r[1]) + np.linalg.norm(r[7] - r[4]))
    if r.size == 57:
        h = r.reshape(19, 3)
        return float(np.linalg.norm(h[_LEFT_LEG_19[1]]) + np.linalg.norm(h[_LEFT_LEG_19[2]]))
    raise ValueError(f"rest must be rest joints (24, 3) or a skeleton (19, 3), got {r.shape}")


def _soft_below(x: np.ndarray, x0: float) -> np.ndarray:
    return 1.0 / (1.0 + (x / x0) ** 4)


class GaitTranslator:
    """``step(joints, root_ori, ankle_acc=None) -> root position (3,)`` once per frame.

    ``joints``: root-relative joint positions in the root frame, (19, 3) in
    ``POSITION_JOINTS`` order (as the FIP network outputs them) or (24, 3) by joint index;
    ``root_ori``: the root's world rotation (3, 3); ``ankle_acc``: (2, 3) world acceleration
    of the left and right shank sensors, gravity-free, or None. After a step, ``contact``
    (2,) holds each foot's probability, ``stance`` the chosen foot, ``confidence`` the blend
    weight and ``feet`` (2, 3) the ankles' world positions.
    """

    def __init__(self, rest=None, fps: float = 60.0, ankle_height: float | None = None,
                 contact_speed: float = 0.3, contact_height: float = 0.08,
                 contact_acc: float = 8.0, floor_pull: float = 0.05, speed_smoothing: float = 0.5,
                 switch_margin: float = 0.2):
        self.leg = DEFAULT_LEG if rest is None else leg_length(rest)
        # the ankle joint's height over the floor, standing (the body table's fit)
        self.ankle_height = (ANKLE_HEIGHT[0] + ANKLE_HEIGHT[1] * self.leg if ankle_height is None
                             else float(ankle_height))
        self.fps = float(fps)
        self.contact_speed, self.contact_height = float(contact_speed), float(contact_height)
        self.contact_acc, self.floor_pull = float(contact_acc), float(floor_pull)
        self.speed_smoothing = float(speed_smoothing)
        self.switch_margin = float(switch_margin)
        self.rejected = 0  # frames with non-finite input: the position is held
        self.reset()

    def reset(self, position=None) -> None:
        """Start again; the next frame puts the feet on the floor under ``position`` (x, z)."""
        self.position = np.zeros(3)
        self._start = None if position is None else np.asarray(position, np.float64)
        self._prev_feet: np.ndarray | None = None  # root-relative world-oriented ankles
        self._last_disp = np.zeros(3)
        self._world_vel = np.zeros((2, 3))  # smoothed estimate of each foot's world motion
        self.contact = np.ones(2)
        self.stance = 0
        self.confidence = 1.0
        self.feet = np.zeros((2, 3))

    def _ankles(self, joints) -> np.ndarray:
        j = np.asarray(joints, dtype=np.float64)
        if j.shape == (19, 3):
            return j[list(_ANKLES_19)]
        if j.shape == (24, 3):
            return j[list(_ANKLES_24)] - j[0]
        raise ValueError(f"joints must be (19, 3) or (24, 3), got {j.shape}")

    def step(self, joints, root_ori, ankle_acc=None) -> np.ndarray:
        ankles = self._ankles(joints)
        rot = np.asarray(root_ori, dtype=np.float64).reshape(3, 3)
        acc = None if ankle_acc is None else np.asarray(ankle_acc, dtype=np.float64).reshape(2, 3)
        if not (np.isfinite(ankles).all() and np.isfinite(rot).all()
                and (acc is None or np.isfinite(acc).all())):
            self.rejected += 1
            return self.position.copy()
        feet = ankles @ rot.T  # root-relative, world-oriented

        if self._prev_feet is None:  # first frame: standing on the floor
            start = np.zeros(3) if self._start is None else self._start
            self.position = np.array([start[0], self.ankle_height - feet[:, 1].min(), start[2]])
            self._prev_feet = feet
            self.feet = feet + self.position
            return self.position.copy()

        delta = feet - self._prev_feet            # (2, 3) root-relative motion this frame
        candidates = -delta                       # root displacement keeping each foot still
        k = self.speed_smoothing
        self._world_vel = k * self._world_vel + (1 - k) * (delta + self._last_disp)
        # horizontal only: the floor clamp and pull move the root vertically, not the feet
        speed = np.linalg.norm(self._world_vel[:, [0, 2]], axis=1) * self.fps
        height = feet[:, 1] - feet[:, 1].min()    # over the lower foot
        c = _soft_below(speed, self.contact_speed) * _soft_below(height, self.contact_height)
        if acc is not None:
            c = c * _soft_below(np.linalg.norm(acc, axis=1), self.contact_acc)
        stance = int(np.argmax(c))
        if c[self.stance] >= c[stance] - self.switch_margin:
            stance = self.stance  # keep the planted foot: its errors telescope, a switch's add up
        p_max = float(c[stance])
        w = (min(max(p_max, 0.5), 0.9) - 0.5) / 0.4
        v1 = candidates[stance]
        total = float(c.sum())
        # double support or an unsure choice: both feet, by likelihood
        v2 = (c[:, None] * candidates).sum(0) / total if total > 1e-9 else v1
        disp = v2 + w * (v1 - v2)

        pos = self.position + disp
        low = pos[1] + feet[:, 1].min() - self.ankle_height  # lowest ankle over its floor height
        if low < 0:
            pos[1] -= low
        else:
            pos[1] -= self.floor_pull * low
        self._last_disp = pos - self.position
        self.position = pos
        self._prev_feet = feet
        self.contact, self.stance, self.confidence = c, stance, w
        self.feet = feet + pos
        return pos.copy()
