"""The importers' common output: a source skeleton and its motion, before retargeting.

Every importer (BVH, ASF/AMC, AMASS) returns a :class:`SourceMotion`; retargeting to the
SMPL-24 tree reads nothing else. Forward kinematics over the source tree uses
``fip_bridge.body.kinematics`` with the rule ``G_j = G_parent @ L_j`` and
``p_j = p_parent + G_parent @ t_j``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


class MotionFormatError(ValueError):
    """A motion file that cannot be read; the message names the file and line."""

    def __init__(self, path: str, line: int | None, message: str):
        where = f"{path}:{line}" if line is not None else path
        super().__init__(f"{where}: {message}")
        self.path, self.line, self.reason = path, line, message


@dataclass
class SourceMotion:
    name: str                    # clip id, unique within its corpus (e.g. "02_01")
    path: str                    # the file (or archive member) it came from
    joint_names: list[str]       # source joint names, parents before children
    parents: list[int]           # parent index per joint, -1 for the root
    offsets: np.ndarray          # (J, 3) float64 metres: rest translation from the parent,
                                 # in the parent's frame (the root's: its rest position)
    local_rot: np.ndarray        # (T, J, 3, 3) float32 local rotations (relative to zero pose)
    local_trans: np.ndarray      # (T, J, 3) float32 metres: per-frame translation from the
                                 # parent in its frame (== offsets where no position channels;
                                 # the root's row is its world position)
    fps: float
    end_sites: dict[int, np.ndarray] = field(default_factory=dict)  # joint -> end offset (m)
    meta: dict = field(default_factory=dict)  # subject, corpus, licence, source unit, ...

    @property
    def num_frames(self) -> int:
        return int(self.local_rot.shape[0])

