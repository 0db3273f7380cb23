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

``ContactTranslator`` (below; ``--translation contact``) adds what the sensors say: the
shank's angular rate as a stillness term, and flight phases read from the pelvis sensor
(free fall: its gravity-free vertical acceleration near -g), through which the root keeps
the last stance velocity plus the integrated pelvis acceleration, vertically too. The
numbers of both, per motion kind, come from ``fip_bridge.train.translation_eval`` (its
``--method gait,contact``; docs/benchmarks.md has today's table and the command).

Floor: the lowest ankle never goes below ``ankle_height`` above the floor (y = 0), and it
relaxes towards that height (``floor_pull`` per frame, a third of a second at 60 Hz), so
noise in the stance foot's height cannot random-walk the body up off the ground (the
clamp alone would rectify it upwards). The price: jumps are damped and stairs flattened.
The first frame puts the lowest ankle on the floor at the origin. All maths is numpy
float64 on a handful of vectors.
"""

from __future__ import annotations

import math
from collections import deque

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

    def step(self, joints, root_ori, ankle_acc=None, shank_quat=None, pelvis_acc=None) -> np.ndarray:
        # shank_quat, pelvis_acc: ContactTranslator's inputs, unused here (one call for both)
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
        c = self._stillness(c, shank_quat, height)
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
        disp, pull = self._flight(disp, pelvis_acc)

        pos = self.position + disp
        low = pos[1] + feet[:, 1].min() - self.ankle_height  # lowest ankle over its floor height
        if low < 0:
            pos[1] -= low
            self._landed()
        else:
            pos[1] -= pull * self.floor_pull * low
        self._last_disp = pos - self.position
        self.position = pos
        self._prev_feet = feet
        self.contact, self.stance, self.confidence = c, stance, w
        self.feet = feet + pos
        return pos.copy()

    # hooks for ContactTranslator; the gait step is unchanged by them
    def _stillness(self, c: np.ndarray, shank_quat, height: np.ndarray) -> np.ndarray:
        return c

    def _flight(self, disp: np.ndarray, pelvis_acc) -> tuple[np.ndarray, float]:
        return disp, 1.0

    def _landed(self) -> None:
        pass


G = 9.81


def _quat_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) between unit quaternions row by row: a constant calibration on
    either side leaves it unchanged, so the raw sensor quaternions serve."""
    return 2.0 * np.arccos(np.minimum(np.abs(np.einsum("ij,ij->i", a, b)), 1.0))


class ContactTranslator(GaitTranslator):
    """The gait step plus the sensors' own evidence of contact and of flight: the same
    ``step``, with ``shank_quat`` (2, 4), the shank sensors' raw quaternions, and
    ``pelvis_acc`` (3,), the pelvis sensor's gravity-free world acceleration. Without them
    it is the gait step.

    - stillness: each foot's planted probability is also multiplied by a soft step on its
      shank's angular rate (consecutive orientations; ``contact_rate`` rad/s, a weak term:
      a running stance still turns the shank at ~3 rad/s, a swing at 5-8);
    - flight: with no foot on the ground the whole body falls, so the pelvis's vertical
      gravity-free acceleration reads about -g; smoothed over ``flight_window`` frames
      (the realistic sensors' samples come in uneven pairs) a soft step below
      ``-flight_g * g`` gives the flight probability ``f``. Through a flight the root moves
      with ``v_carry``: the last stance velocity (an EMA of the gait step's, weight
      ``carry_smoothing`` on the past) plus the integrated pelvis acceleration, decaying by
      ``flight_decay`` a frame towards the gait step's and capped at ``max_speed``. The
      displacement is ``(1 - f)`` gait + ``f`` carry, vertically too (a jump rises and
      falls with the pelvis); the floor pull is scaled by ``1 - f`` so a flight is not
      pulled down, and the clamp lands it.

    Where the pelvis never reads free fall (walking, standing, turning, sitting) ``f`` is
    ~0 and the root moves as the gait step's.
    """

    def __init__(self, rest=None, fps: float = 60.0, ankle_height: float | None = None,
                 contact_rate: float = 20.0, flight_g: float = 0.5, flight_window: int = 2,
                 carry_smoothing: float = 0.8, flight_decay: float = 0.02,
                 max_speed: float = 8.0, fallback: float = 0.3, fallback_frames: int = 3,
                 **gait_args):
        self.contact_rate, self.flight_g = float(contact_rate), float(flight_g)
        self.flight_window, self.carry_smoothing = int(flight_window), float(carry_smoothing)
        self.flight_decay, self.max_speed = float(flight_decay), float(max_speed)
        self.fallback, self.fallback_frames = float(fallback), int(fallback_frames)
        super().__init__(rest, fps, ankle_height, **gait_args)   # its reset needs the above

    def reset(self, position=None) -> None:
        super().reset(position)
        self.flight = 0.0                # the last frame's flight probability
        self._carry = np.zeros(3)        # m/s: the velocity a flight starts from
        self._stance_v = np.zeros(3)     # m/s: EMA of the gait step's velocity in stance
        self._ay = deque([0.0] * self.flight_window, maxlen=self.flight_window)
        n = self.flight_window + 3                            # recent stance velocities
        self._hist = deque([np.zeros(3)] * n, maxlen=n)
        self._prev_q: np.ndarray | None = None
        self._lost = 0                   # frames in a row with no foot planted, not flying

    def _stillness(self, c, shank_quat, height):
        still = np.ones(2)
        if shank_quat is not None:
            q = np.asarray(shank_quat, np.float64).reshape(2, 4)
            prev, self._prev_q = self._prev_q, q
            if prev is not None and np.isfinite(q).all():
                still = _soft_below(_quat_angle(q, prev) * self.fps, self.contact_rate)
        c = c * still
        self._lost = self._lost + 1 if c.max() < self.fallback and self.flight < 0.5 else 0
        if self._lost > self.fallback_frames:
            # not flying, yet no foot has looked planted for a while: the speed term is
            # judged with the root's own velocity, and a wrong one keeps itself alive (every
            # foot then looks moving). Someone not in free fall stands on a foot: the
            # lower, stiller one.
            c = np.maximum(c, _soft_below(height, self.contact_height) * still)
        return c

    def _flight(self, disp, pelvis_acc):
        if pelvis_acc is None:
            return disp, 1.0
        a = np.asarray(pelvis_acc, np.float64).reshape(3)
        if not np.isfinite(a).all():
            return disp, 1.0
        self._ay.append(float(a[1]))
        # free fall: the smoothed vertical reading under -flight_g g (soft, 1 m/s^2 wide)
        z = sum(self._ay) / len(self._ay) + self.flight_g * G
        f = 1.0 / (1.0 + math.exp(min(max(z, -30.0), 30.0)))
        v_gait = disp * self.fps
        k = self.carry_smoothing
        # the stance velocity is learned only while on the ground
        self._stance_v += (1 - f) * (1 - k) * (v_gait - self._stance_v)
        self._hist.append(self._stance_v.copy())
        if f <= 0.5:
            self._carry = self._stance_v.copy()
            self.flight = f
            return disp + f * (self._carry / self.fps - disp), 1.0 - f
        if self.flight <= 0.5:
            # take-off, seen a few frames late (the smoothing; the lifted foot still looked
            # planted meanwhile): start from the stance velocity from before it
            self._carry = self._hist[0].copy()
        self._carry += a / self.fps + self.flight_decay * (v_gait - self._carry)
        sp = math.hypot(self._carry[0], self._carry[2])
        if sp > self.max_speed:
            self._carry[[0, 2]] *= self.max_speed / sp
        self.flight = f
        return disp + f * (self._carry / self.fps - disp), 1.0 - f

    def _landed(self) -> None:
        self._carry[1] = max(self._carry[1], 0.0)


TRANSLATORS = {"gait": GaitTranslator, "contact": ContactTranslator}
