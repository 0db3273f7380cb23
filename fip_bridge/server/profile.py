"""Per-stage wall time of the server's frames, for ``bench server`` and ``status``.

The engine and the app mark the end of each stage of a frame (``StageTimes.mark``); the
last ``capacity`` frames are kept in one preallocated array. Timing never reaches a pose
or a message, so recordings still replay bit for bit.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

# The frame's stages, in order (docs/benchmarks.md names them the same):
STAGES = (
    "handoff",        # last sample of the frame ingested -> the step starts (loop wake-up)
    "assemble",       # the batch's latest samples read out, site states, pacing
    "calibration",    # calibrators (while one runs), then W R S and W a - o for everyone
    "normalisation",  # FIP's root-relative inputs, all performers at once
    "model",          # restarts (reset_rows) and the batched model step (with the fused
                      #   frame graph also calibration's W R S, normalisation and FK)
    "translation",    # gait translation (with --translation)
    "fk",             # world rotations, joint positions, quaternions, the finite check
    "poses",          # one PerformerPose per active performer, flags
    "encode",         # frame messages, once per (performer, convention), into the queues
    "send",           # -> the first of them written to a client's socket (after "encoded":
)                     #    in the end-to-end figure, not in the server's latency)
_INDEX = {s: i for i, s in enumerate(STAGES)}


class StageTimes:
    def __init__(self, capacity: int = 2048, clock=time.perf_counter):
        self.clock = clock
        self.ms = np.zeros((capacity, len(STAGES)))
        self.t = np.full(capacity, np.nan)       # each frame's ``now`` (the server's clock)
        self.frames = 0
        self._row = self.ms[0]
        self._t = 0.0

    def begin(self, now: float, handoff_s: float = 0.0) -> None:
        """A new frame at ``now``; ``handoff_s``: how long it waited to start."""
        k = self.frames % len(self.ms)
        self._row = self.ms[k]
        self._row[:] = 0.0
        self.t[k] = now
        self._row[0] = handoff_s * 1e3
        self.frames += 1
        self._t = self.clock()

    def mark(self, stage: str) -> None:
        """``stage`` ends now (it began at the previous mark)."""
        t = self.clock()
        self._row[_INDEX[stage]] += (t - self._t) * 1e3
        self._t = t

    def save(self, path: str | Path) -> None:
        """The kept frames (``t``, ``ms`` per stage) as ``.npz``, replaced atomically."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp.npz")
        n = min(self.frames, len(self.ms))
        order = np.argsort(self.t[:n], kind="stable")
        np.savez(tmp, t=self.t[:n][order], ms=self.ms[:n][order], stages=np.array(STAGES))
        os.replace(tmp, path)

    @staticmethod
    def summary(rows: np.ndarray) -> dict:
        """Median and p99 (ms) of each stage over ``rows`` (frames x stages) and of their sum."""
        out = {"frames": int(len(rows))}
        if not len(rows):
            return out
        for i, s in enumerate(STAGES):
            out[s] = {"median_ms": round(float(np.median(rows[:, i])), 4),
                      "p99_ms": round(float(np.percentile(rows[:, i], 99)), 4)}
        total = rows.sum(1)
        out["total"] = {"median_ms": round(float(np.median(total)), 4),
                        "p99_ms": round(float(np.percentile(total, 99)), 4)}
        return out
