"""One motion clip on SMPL-24 at the model rate, with its subject's own body: what both the
dataset builder and the ``replay`` input's synthesis start from.

``smpl_clip`` retargets a source clip (or passes one already on SMPL-24, AMASS, through),
drops glitch frames and resamples to 60 Hz; ``own_measurements`` reads FIP's four body
measurements off the clip's rest skeleton (mocap files carry no sex: the nearest body of the
table, by the three lengths, lends its own).
"""

from __future__ import annotations

import numpy as np
import torch

from ..body.shapes import BodyTable, measurements_from_joints
from .resample import resample, trim_glitches
from .retarget import JointMap, Retargeted, retarget
from .source import SourceMotion

MIN_FRAMES = 30  # clips shorter than half a second at 60 Hz teach nothing
EXACT = {"pos_mean_m": 0.0, "pos_max_m": 0.0, "dir_mean_deg": 0.0, "dir_max_deg": 0.0}


def smpl_clip(src: SourceMotion | Retargeted, jmap: JointMap | None = None) -> tuple[Retargeted, dict]:
    """-> ``(clip at 60 Hz, retarget fidelity)``; ``ValueError`` for a clip too short."""
    clip, fid = (src, dict(EXACT)) if isinstance(src, Retargeted) else retarget(src, jmap)
    clip = resample(trim_glitches(clip))
    if clip.local_rot.shape[0] < MIN_FRAMES:
        raise ValueError(f"{getattr(src, 'path', src.name)}: only {clip.local_rot.shape[0]} frames at 60 Hz")
    return clip, fid


def own_measurements(rest: torch.Tensor, table: BodyTable) -> torch.Tensor:
    """FIP's (sex, height, arm, leg) of a rest skeleton (24, 3), sex from ``table``."""
    meas = measurements_from_joints(rest, torch.tensor(0.0, dtype=rest.dtype))
    d = np.abs(np.asarray(table.measurements)[:, 1:] - meas[1:].numpy()).sum(-1)
    meas[0] = float(table.measurements[int(d.argmin()), 0])
    return meas
