"""A TransPose-style pose network (Yi et al., SIGGRAPH 2021), the strongest peer with
published code, rebuilt from the paper's description on FIP's training contract so one
training loop and one evaluator serve both.

TransPose estimates pose in three stages, each an RNN block ``Linear -> ReLU -> 2-layer
bidirectional LSTM -> Linear`` (input dropout 0.2), fed the six IMUs' root-relative
accelerations and rotations (72 values: 6 x 3 accelerations, then 6 x 9 rotations, root
last) plus the previous stage's output::

    Pose-S1  imu                  -> 5 leaf positions   (hidden 256)
    Pose-S2  leaves + imu         -> 19 joint positions (hidden 64)
    Pose-S3  joints + imu         -> 15 rotations, 6D   (hidden 128)

Differences from the original, all to share FIP's data and metrics: joints are FIP's 19
``POSITION_JOINTS`` (TransPose uses 23), leaves follow ``LEAF_JOINTS``. The root's slot holds
what TransPose feeds there, the root sensor's acceleration in its own frame and its global
rotation (``root``, from ``imu.normalization.root_sensor``: FIP's ``x`` holds only the five
root-relative sensors); checkpoints from before that (``root_sensor = False``) see the
constant zero acceleration / identity rotation instead. Body measurements and the initial
pose are ignored (TransPose has neither). Its translation branch is not part of the pose
comparison.

Training adds Gaussian noise to the intermediate positions fed to the next stage (the
paper trains each stage on noisy inputs so it tolerates the previous stage's errors);
``leaf_noise``/``joint_noise`` are those standard deviations in metres.

Online, TransPose re-runs the biLSTMs every frame over a window of ``past`` frames, the
current one and ``future`` frames, and reports the window's frame ``past``: the output lags
the input by ``future`` frames (``TransPoseStream.delay``). Until a window has seen that many
frames, the first one fills it, as the original's online mode pads.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ..body.joints import LEAF_JOINTS, POSITION_JOINTS, REGRESSED_JOINTS
from ..body.rotations import r6d_to_matrix
from .fip import local_rotations

N_IMU = 6 * 3 + 6 * 9


class BiRNN(nn.Module):
    """TransPose's RNN block: dropout on the input, a ReLU'd linear embedding, a 2-layer
    bidirectional LSTM and a linear read-out of both directions."""

    def __init__(self, n_in: int, n_out: int, hidden: int, dropout: float):
        super().__init__()
        self.dropout = nn.Dropout(dropout)
        self.embed = nn.Linear(n_in, hidden)
        self.lstm = nn.LSTM(hidden, hidden, num_layers=2, bidirectional=True, batch_first=True)
        self.out = nn.Linear(2 * hidden, n_out)

    def forward(self, x: Tensor) -> Tensor:
        z, _ = self.lstm(torch.relu(self.embed(self.dropout(x))))
        return self.out(z)


def imu_vector(x: Tensor, root: Tensor | None = None) -> Tensor:
    """``x (..., 5, 12)`` and ``root (..., 12)`` -> TransPose's 72-value input, the root
    sensor last; ``root`` None: zero acceleration and identity rotation (a sensor in its own
    frame, what the peer saw before it read the root sensor)."""
    if root is None:
        root = torch.cat((x.new_zeros(x.shape[:-2] + (3,)),
                          torch.eye(3, dtype=x.dtype, device=x.device).flatten().expand(x.shape[:-2] + (9,))), -1)
    return torch.cat((x[..., :3].flatten(-2), root[..., :3], x[..., 3:].flatten(-2), root[..., 3:]), -1)


class TransPose(nn.Module):
    """The three pose stages; ``forward`` follows FIP's contract (see module docstring)."""

    def __init__(self, hidden: tuple[int, int, int] | list[int] = (256, 64, 128),
                 dropout: float = 0.2, past: int = 20, future: int = 5,
                 leaf_noise: float = 0.04, joint_noise: float = 0.025, root_sensor: bool = True):
        super().__init__()
        h1, h2, h3 = (int(h) for h in hidden)
        self.config = {"hidden": [h1, h2, h3], "dropout": float(dropout), "past": int(past),
                       "future": int(future), "leaf_noise": float(leaf_noise),
                       "joint_noise": float(joint_noise), "root_sensor": bool(root_sensor)}
        self.wants_root = bool(root_sensor)   # callers pass ``root`` (train, evaluate, engine)
        n_leaf, n_joint = 3 * len(LEAF_JOINTS), 3 * len(POSITION_JOINTS)
        self.pose_s1 = BiRNN(N_IMU, n_leaf, h1, dropout)
        self.pose_s2 = BiRNN(n_leaf + N_IMU, n_joint, h2, dropout)
        self.pose_s3 = BiRNN(n_joint + N_IMU, 6 * len(REGRESSED_JOINTS), h3, dropout)

    def _noisy(self, p: Tensor, std: float) -> Tensor:
        return p + torch.randn_like(p) * std if self.training and std > 0 else p

    def forward(self, x: Tensor, measurements: Tensor | None = None,
                initial_pose: Tensor | None = None, root: Tensor | None = None) -> dict[str, Tensor]:
        """``x (B, T, 5, 12)``, ``root (B, T, 12)`` -> ``leaf_positions (B, T, 5, 3)``,
        ``joint_positions (B, T, 19, 3)``, ``global_rotations (B, T, 15, 3, 3)``,
        ``local_rotations (B, T, 24, 3, 3)``, root frame. ``measurements`` and
        ``initial_pose`` are unused."""
        if x.dim() != 4 or x.shape[-2:] != (5, 12):
            raise ValueError(f"expected x (B, T, 5, 12), got {tuple(x.shape)}")
        if self.wants_root and (root is None or root.shape != x.shape[:2] + (12,)):
            raise ValueError(f"this peer reads the root sensor: expected root {tuple(x.shape[:2]) + (12,)}, "
                             f"got {None if root is None else tuple(root.shape)}")
        imu = imu_vector(x, root if self.wants_root else None)
        leaves = self.pose_s1(imu)
        joints = self.pose_s2(torch.cat((self._noisy(leaves, self.config["leaf_noise"]), imu), -1))
        r6 = self.pose_s3(torch.cat((self._noisy(joints, self.config["joint_noise"]), imu), -1))
        glob = r6d_to_matrix(r6.unflatten(-1, (len(REGRESSED_JOINTS), 6)))
        return {"leaf_positions": leaves.unflatten(-1, (len(LEAF_JOINTS), 3)),
                "joint_positions": joints.unflatten(-1, (len(POSITION_JOINTS), 3)),
                "global_rotations": glob, "local_rotations": local_rotations(glob)}

    def make_stream(self) -> "TransPoseStream":
        return TransPoseStream(self)


class TransPoseStream:
    """TransPose's online mode with FIPStream's interface: ``reset`` then ``step(x (B, 5,
    12), root (B, 12))``. Each step slides a window of ``past + 1 + future`` frames by one and
    re-runs the whole network over it; the output of step ``k`` is the window's frame
    ``past``, i.e. input frame ``k - future``. As the original's online mode does, a row's
    first frame fills its whole window (so the first ``future`` steps report frame 0, seen
    with copies of itself around it). ``reset_rows`` restarts some rows: their next frame
    fills their window anew; every row always runs in the one batch."""

    def __init__(self, model: TransPose):
        self.model = model
        self.wants_root = model.wants_root
        self.past, self.delay = model.config["past"], model.config["future"]
        self.size = self.past + 1 + self.delay
        self.window: Tensor | None = None   # (B, size, 5 * 12 + 12): frames and roots
        self.fresh: Tensor | None = None    # (B,) rows whose next frame fills their window
        self.batch: int | None = None

    @torch.no_grad()
    def reset(self, measurements: Tensor, initial_pose: Tensor) -> dict[str, Tensor]:
        """Forget every performer's frames; TransPose has no per-performer context."""
        self.batch, self.window = int(measurements.shape[0]), None
        self.fresh = torch.ones(self.batch, dtype=torch.bool)
        return {}

    def reset_rows(self, idx, measurements: Tensor, initial_pose: Tensor) -> None:
        if self.batch is None:
            raise RuntimeError("TransPoseStream.reset_rows before reset")
        self.fresh[torch.as_tensor(idx, dtype=torch.long)] = True

    @torch.no_grad()
    def step(self, x: Tensor, root: Tensor | None = None) -> dict[str, Tensor]:
        """``x (B, 5, 12)``, ``root (B, 12)`` (the root sensor, for a peer that reads it)."""
        if self.batch is None:
            raise RuntimeError("TransPoseStream.step before reset")
        if x.shape != (self.batch, 5, 12):
            raise ValueError(f"expected x ({self.batch}, 5, 12), got {tuple(x.shape)}")
        if root is None:
            if self.wants_root:
                raise ValueError("this peer reads the root sensor: step(x, root (B, 12))")
            root = x.new_zeros(self.batch, 12)
        elif root.shape != (self.batch, 12):
            raise ValueError(f"expected root ({self.batch}, 12), got {tuple(root.shape)}")
        frame = torch.cat((x.flatten(-2), root), -1)[:, None]
        if self.window is None:
            self.window = frame.expand(-1, self.size, -1).clone()
        else:
            self.window = torch.cat((self.window[:, 1:], frame), 1)
            if self.fresh.any():
                self.window[self.fresh] = frame[self.fresh].expand(-1, self.size, -1)
        self.fresh[:] = False
        w = self.window
        res = self.model(w[..., :60].unflatten(-1, (5, 12)), root=w[..., 60:])
        return {k: v[:, self.past] for k, v in res.items()}
