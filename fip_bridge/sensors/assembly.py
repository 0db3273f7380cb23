"""Frame assembly: the latest sample of each of one performer's six sites, as one frame.

Inputs deliver samples one at a time, at their own rates and with their own gaps; the model
wants one frame of six sensors at its rate (60 Hz). ``FrameAssembler`` keeps the newest
sample per site (``fip_bridge.body.joints.SENSOR_SITES`` order) in preallocated numpy
arrays, so ``push`` is a few stores and ``frame`` a few copies: it runs for every sample of
every performer.

A site silent for more than ``stale_after`` seconds is "stale", one never heard from is
"missing"; either marks the frame ``degraded`` while the last value is held (identity and
zero before the first sample). A site recovers by itself with its next sample. Time is
passed in (``now``, seconds on the server's monotonic clock): no clocks in here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..body.joints import NUM_SENSORS
from .sample import SensorSample

STREAMING, STALE, MISSING = "streaming", "stale", "missing"
# A quaternion this far from unit length is a broken sample, not rounding: drop it.
_QUAT_NORM_TOLERANCE = 0.1
# Sane bound on gravity-free acceleration (m/s^2, about 20 g): beyond it the sample is junk.
_ACC_LIMIT = 200.0


@dataclass(frozen=True, slots=True)
class AssembledFrame:
    ori: np.ndarray        # (6, 4) float32 wxyz, unit, sensor -> world
    acc: np.ndarray        # (6, 3) float32 m/s^2, world, gravity removed
    arrival: np.ndarray    # (6,) float64 arrival time of each site's last sample (NaN: never)
    rate_hz: np.ndarray    # (6,) float64 EMA of each site's sample rate (0: not yet known)
    state: tuple[str, ...]  # per site: "streaming" | "stale" | "missing"
    degraded: bool         # some site stale or missing (its last value is held)
    complete: bool         # every site seen at least once
    t_last: float          # arrival time of the newest sample (NaN: none yet), for latency


@dataclass(frozen=True, slots=True)
class SiteRows:
    """Where a ``FrameAssembler`` keeps its sites' latest values; ``batch(n)`` gives ``n``
    performers' rows in shared arrays (each ``FrameAssembler(rows=rows[i])``)."""

    ori: np.ndarray        # (..., 6, 4) float32
    acc: np.ndarray        # (..., 6, 3) float32
    arrival: np.ndarray    # (..., 6) float64, NaN: never
    interval: np.ndarray   # (..., 6) float64, EMA of seconds between samples, 0: unknown

    @classmethod
    def batch(cls, n: int) -> "SiteRows":
        return cls(np.zeros((n, NUM_SENSORS, 4), np.float32), np.zeros((n, NUM_SENSORS, 3), np.float32),
                   np.full((n, NUM_SENSORS), np.nan), np.zeros((n, NUM_SENSORS)))

    @classmethod
    def single(cls) -> "SiteRows":
        return cls.batch(1)[0]

    def __getitem__(self, i: int) -> "SiteRows":
        return SiteRows(self.ori[i], self.acc[i], self.arrival[i], self.interval[i])

    def rate_hz(self) -> np.ndarray:
        """Each site's sample rate (0: not yet known)."""
        out = np.zeros(self.interval.shape)
        np.divide(1.0, self.interval, out=out, where=self.interval > 0)
        return out


class FrameAssembler:
    """One performer's six sites. ``push(site, sample, now)`` per sample, ``frame(now)`` per
    model tick. ``rate_alpha`` is the EMA weight of the newest inter-arrival interval."""

    def __init__(self, stale_after: float = 0.1, rate_alpha: float = 0.1,
                 rows: "SiteRows | None" = None):
        if not stale_after > 0:
            raise ValueError(f"stale_after must be > 0 s, got {stale_after}")
        if not 0 < rate_alpha <= 1:
            raise ValueError(f"rate_alpha must be in (0, 1], got {rate_alpha}")
        self.stale_after = float(stale_after)
        self.rate_alpha = float(rate_alpha)
        # ``rows``: views into a caller's arrays (the server's batch of performers), so the
        # whole batch is read in one copy per frame instead of one ``frame()`` per performer
        r = rows or SiteRows.single()
        self._ori, self._acc, self._arrival, self._interval = r.ori, r.acc, r.arrival, r.interval
        self.accepted = 0
        self.dropped = 0  # malformed samples (bad site, non-finite, non-unit quaternion)
        self.reset()

    def reset(self) -> None:
        """Forget every site (a new session, or a performer remapped to other sensors)."""
        self._ori[:] = (1.0, 0.0, 0.0, 0.0)
        self._acc[:] = 0.0
        self._arrival[:] = np.nan
        self._interval[:] = 0.0

    def push(self, site: int, sample: SensorSample, now: float) -> bool:
        """Store a sample as ``site``'s latest; False (and counted) when it is malformed."""
        q, a = sample.quat, sample.acc
        if not (isinstance(site, (int, np.integer)) and 0 <= site < NUM_SENSORS
                and len(q) == 4 and len(a) == 3):
            self.dropped += 1
            return False
        w, x, y, z = q
        n2 = w * w + x * x + y * y + z * z
        ax, ay, az = a
        # NaN fails every comparison, so these also reject non-finite values
        if not (abs(n2 - 1.0) <= 2 * _QUAT_NORM_TOLERANCE
                and abs(ax) <= _ACC_LIMIT and abs(ay) <= _ACC_LIMIT and abs(az) <= _ACC_LIMIT
                and now == now):
            self.dropped += 1
            return False
        inv = 1.0 / n2 ** 0.5
        self._ori[site] = (w * inv, x * inv, y * inv, z * inv)
        self._acc[site] = a
        last = self._arrival[site]
        dt = now - last  # NaN on the first sample
        # a gap is not a rate: only intervals of a live stream update the estimate
        if 0 < dt <= self.stale_after:
            prev = self._interval[site]
            self._interval[site] = dt if prev == 0 else prev + self.rate_alpha * (dt - prev)
        if not now < last:  # a clock that steps back never makes a site look fresher
            self._arrival[site] = now
        self.accepted += 1
        return True

    def states(self, now: float) -> tuple[str, ...]:
        age = now - self._arrival
        return tuple(MISSING if a != a else (STALE if a > self.stale_after else STREAMING)
                     for a in age)

    def frame(self, now: float) -> AssembledFrame:
        """The current frame (copies: later pushes never change a frame already handed out)."""
        state = self.states(now)
        seen = ~np.isnan(self._arrival)
        rate = np.zeros(NUM_SENSORS)
        np.divide(1.0, self._interval, out=rate, where=self._interval > 0)
        return AssembledFrame(
            ori=self._ori.copy(), acc=self._acc.copy(), arrival=self._arrival.copy(),
            rate_hz=rate, state=state,
            degraded=any(s != STREAMING for s in state),
            complete=bool(seen.all()),
            t_last=float(np.max(self._arrival[seen])) if seen.any() else float("nan"),
        )
