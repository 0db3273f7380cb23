"""When to step: as soon as every streaming site of every active performer has a new sample
(so latency is not a tick's phase), held to the model rate, or at the deadline with whatever
is there. Sensors well above the model rate (``fast_grid``) keep a fixed grid instead of
locking onto their phase. Pure state over the times passed in; the engine owns one.
"""

from __future__ import annotations

import numpy as np

ALL_SITES = (1 << 6) - 1
_BITS = 1 << np.arange(6)


class Pacer:
    def __init__(self, n: int, fps: float, stale_after: float):
        self.period = 1.0 / fps
        self.stale_after = stale_after
        self.next_t: float | None = None
        self.fast_grid = False
        self._fresh = np.zeros(n, np.int64)        # bitmask of sites updated since the last step
        self._arrival = np.full((n, 6), -np.inf)   # which sites still stream
        self._seen = np.zeros(n, np.int64)         # bitmask of sites ever heard from
        # how many performers stream (all six sites seen) and how many of them sent anything
        # since the last step: ``due`` is asked after every packet, and until every one
        # has, the full check cannot pass
        self._n_active = self._n_touched = 0

    def sample(self, i: int, site: int, now: float) -> None:
        """Performer ``i``'s ``site`` took a sample at ``now``."""
        was_fresh, was_active = self._fresh[i] != 0, self._seen[i] == ALL_SITES
        self._fresh[i] |= 1 << site
        self._seen[i] |= 1 << site
        self._arrival[i, site] = now
        if not was_active and self._seen[i] == ALL_SITES:
            self._n_active += 1
            self._n_touched += 1
        elif was_active and not was_fresh:
            self._n_touched += 1

    def _all_fresh(self, now: float) -> bool:
        """Every streaming site of every active performer has a new sample, and they belong
        to one burst: a frame's samples all arrived within half a period. (Stepping inline
        at the first sample of the next burst, with the rest of the batch a period old,
        would otherwise lock the steps onto the wrong phase, a period late for all but one.)"""
        if self._n_touched < self._n_active or self._n_active == 0:
            return False
        active = self._seen == ALL_SITES
        live = (now - self._arrival) <= self.stale_after
        need = (live * _BITS).sum(-1)
        if not (((self._fresh & need) == need)[active].all() and (need[active] > 0).all()):
            return False
        t = self._arrival[active][live[active]]
        return bool(t.max() - t.min() <= self.period / 2)

    def due(self, now: float) -> bool:
        if self.next_t is None:
            return self._all_fresh(now)
        if now >= self.next_t + self.period / 4:
            return True
        if self._all_fresh(now):
            return now >= self.next_t - (0.0 if self.fast_grid else self.period / 4)
        return False

    def wakeup(self, now: float) -> float:
        """When ``due`` may turn true without new input."""
        if self.next_t is None:
            return now + self.period
        if self._all_fresh(now):
            return self.next_t - (0.0 if self.fast_grid else self.period / 4)
        return self.next_t + self.period / 4

    def advance(self, now: float) -> None:
        """A step runs at ``now``: the next frame's deadline."""
        late = self.next_t is not None and now >= self.next_t + self.period / 4
        if self.next_t is None or (not late and not self.fast_grid):
            self.next_t = now + self.period            # lock onto the sensors' phase
        else:
            self.next_t += self.period                 # keep the grid
            if self.next_t < now - self.period:        # overran: resync, never burst
                self.next_t = now + self.period
        self._fresh[:] = 0
        self._n_touched = 0
