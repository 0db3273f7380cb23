"""``EvalSequence``: one performer's recording as the evaluator reads it, whatever made it
(a dataset shard, a motion file, DIP-IMU)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..body.joints import REGRESSED_JOINTS
from .metrics import root_fk


@dataclass
class EvalSequence:
    """One performer's recording: network input and ground truth (model frame, 60 Hz)."""
    name: str
    corpus: str
    imu_norm: torch.Tensor       # (T, 5, 12) FIP's normalised input
    gt_local: torch.Tensor       # (T, 24, 3, 3) true local rotations (pelvis: world)
    rest_joints: torch.Tensor    # (24, 3) the performer's T-pose
    measurements: torch.Tensor   # (4,) sex, height, arm, leg
    body: int = -1               # body-table row (for the Mesh metric), -1: none
    imu_root: torch.Tensor | None = None  # (T, 12) the root sensor for the TransPose peer
                                          # (``imu.normalization.root_sensor``)

    def __len__(self) -> int:
        return int(self.imu_norm.shape[0])

    def initial_pose(self) -> torch.Tensor:
        """(15, 3, 3): the first frame's root-relative globals of the regressed joints."""
        glob, _ = root_fk(self.gt_local[:1], self.rest_joints)
        return glob[0, list(REGRESSED_JOINTS)].float()
