"""Training windows: a dataset split in memory, sampled so no corpus drowns the others.

The open corpus is lopsided: Bandai's three actors are ~75% of the frames, CMU's many
performers a tenth. Drawing windows uniformly over frames would teach mostly three people,
so each window first picks a corpus family by ``family_weights`` (families not named share
what is left in proportion to their frames), then a sequence of that family in proportion
to its length, then a start. A sequence shorter than the window (a fifth of Bandai-2's
frames are in clips under 200 frames) still counts: its window is the whole clip, padded by
repeating its last frame, and ``mask`` marks the real frames for the losses. The networks
are causal, so padding after the clip never changes what came before it.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
from torch import Tensor

from ..body import kinematics as K
from ..body import rotations as R
from ..body.joints import POSITION_JOINTS, REGRESSED_JOINTS, UPPER_BODY_JOINTS
from ..imu.corruption import CorruptionConfig
from ..imu.normalization import root_sensor
from .dataset import family, sensor_inputs
from .shards import iter_sequences


def root_frame_targets(glob: Tensor, pos: Tensor) -> tuple[Tensor, Tensor]:
    """Posed frames ``glob (F, 24, 3, 3)``, ``pos (F, 24, 3)`` -> the training targets in
    the root frame: the 19 joint positions relative to the root (F, 19, 3) and the 15
    regressed rotations (F, 15, 9)."""
    root_t = glob[..., 0, :, :].transpose(-1, -2)[..., None, :, :]
    p = (root_t @ (pos - pos[..., :1, :])[..., None])[..., 0]
    return p[..., list(POSITION_JOINTS), :], (root_t @ glob[..., list(REGRESSED_JOINTS), :, :]).flatten(-2)


def parse_weights(text: str) -> dict[str, float]:
    """``"cmu=0.5,bandai=0.35"`` -> ``{"cmu": 0.5, "bandai": 0.35}`` (``""``: by frames)."""
    out: dict[str, float] = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        name, sep, value = part.partition("=")
        try:
            w = float(value)
        except ValueError:
            w = -1.0
        if not sep or not name or not w >= 0:
            raise ValueError(f"family weight {part!r}: write family=weight, e.g. cmu=0.5")
        out[name.strip()] = w
    if sum(out.values()) > 1.0 + 1e-9:
        raise ValueError(f"family weights {text!r} add up to more than 1")
    return out


class WindowData:
    """A split held in memory as flat per-frame arrays plus per-sequence indices, with the
    targets already in the root frame (so a training step is only slicing)."""

    def __init__(self, folder: str | Path, split: str, max_sequences: int | None = None,
                 family_weights: dict[str, float] | None = None, root: bool = False,
                 poses: bool = False):
        """``root``: also keep the root sensor per frame (``root_sensor``: only the TransPose
        peer reads it; 48 bytes a frame that FIP's runs need not hold). ``poses``: also keep
        the local rotations, root positions and rest skeletons that body mixing re-poses
        (``mixed``; 400 bytes a frame)."""
        keep_root = root
        x, root, pos, rot, meas, skel, starts, lens, fams = [], [], [], [], [], [], [], [], []
        local, root_pos, rest, acc_n = [], [], [], []
        offset = 0
        for k, seq in enumerate(iter_sequences(folder, split)):
            if max_sequences is not None and k >= max_sequences:
                break
            p, r = root_frame_targets(R.quat_to_matrix(torch.as_tensor(seq["global_rot"])),
                                      torch.as_tensor(seq["joint_pos"]))
            x.append(torch.as_tensor(seq["imu_norm"]))
            if keep_root:
                root.append(root_sensor(R.quat_to_matrix(torch.as_tensor(seq["imu_ori"])),
                                        torch.as_tensor(seq["imu_acc"])))
            if poses:
                local.append(torch.as_tensor(seq["local_rot"]))
                root_pos.append(torch.as_tensor(seq["joint_pos"][:, 0]))
                rest.append(torch.as_tensor(seq["rest_joints"]))
                acc_n.append(int(seq["seq_acc_n"]))
            pos.append(p)
            rot.append(r)
            meas.append(torch.as_tensor(seq["measurements"]))
            skel.append(torch.as_tensor(seq["skeleton"]).flatten())
            fams.append(family(str(seq["seq_corpus"])))
            starts.append(offset)
            lens.append(len(p))
            offset += len(p)
        if not lens:
            raise ValueError(f"{folder}: the {split!r} split is empty")
        self.x = torch.cat(x).float()                 # (F, 5, 12)
        self.root = torch.cat(root).float() if keep_root else None   # (F, 12) the peer's
        self.pos = torch.cat(pos).float()             # (F, 19, 3)
        self.rot = torch.cat(rot).float()             # (F, 15, 9)
        self.meas = torch.stack(meas).float()         # (S, 4)
        self.skel = torch.stack(skel).float()         # (S, 57)
        if poses:   # body mixing's raw material
            self.local = torch.cat(local).float()     # (F, 24, 4) local rotations, quaternions
            self.root_pos = torch.cat(root_pos).float()   # (F, 3)
            self.rest = torch.stack(rest).float()     # (S, 24, 3)
            self.acc_n = acc_n                        # (S,) each sequence's acceleration stencil
        self.starts = torch.tensor(starts)
        self.lens = torch.tensor(lens)
        self.frames = int(self.lens.sum())
        self.families = fams
        self.weights = self._sequence_weights(family_weights or {})

    def _sequence_weights(self, shares: dict[str, float]) -> Tensor:
        """Per-sequence draw probabilities: family share x the sequence's share of its family."""
        lens = self.lens.double()
        frames: dict[str, float] = {}
        for f, n in zip(self.families, lens.tolist()):
            frames[f] = frames.get(f, 0.0) + n
        named = {f: w for f, w in shares.items() if f in frames}
        rest = [f for f in frames if f not in named]
        left = max(0.0, 1.0 - sum(named.values()))
        rest_frames = sum(frames[f] for f in rest)
        share = dict(named)
        share.update({f: left * frames[f] / rest_frames for f in rest} if rest_frames else {})
        w = torch.tensor([share[f] / frames[f] for f in self.families], dtype=torch.float64) * lens
        if float(w.sum()) <= 0:
            raise ValueError(f"family weights {shares} leave nothing to draw from")
        return w / w.sum()

    def family_shares(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for f, w in zip(self.families, self.weights.tolist()):
            out[f] = out.get(f, 0.0) + w
        return {f: round(v, 4) for f, v in sorted(out.items())}

    def sample(self, n: int, window: int, gen: torch.Generator,
               speed_range: tuple[float, float] | None = None, mixing: float = 0.0) -> dict[str, Tensor]:
        """``n`` windows of ``window`` frames, sequences drawn by ``weights``; with
        ``speed_range`` each window plays its clip at a log-uniform speed in that range;
        with ``mixing`` that share of the windows is re-posed by ``mixed`` (at 1x)."""
        seq = torch.multinomial(self.weights, n, replacement=True, generator=gen)
        speed = None
        if speed_range is not None:
            lo, hi = math.log(speed_range[0]), math.log(speed_range[1])
            speed = torch.exp(lo + (hi - lo) * torch.rand(n, generator=gen, dtype=torch.float64))
        span = window if speed is None else torch.ceil((window - 1) * speed).long() + 1
        room = (self.lens[seq] - span + 1).clamp(min=1).double()
        off = (torch.rand(n, generator=gen, dtype=torch.float64) * room).long()
        out = self.windows(seq, off, window, speed)
        if mixing > 0:
            rows = (torch.rand(n, generator=gen) < mixing).nonzero()[:, 0]
            if len(rows):
                for k, v in self.mixed(seq[rows], off[rows], window, gen).items():
                    out[k] = out[k].clone()
                    out[k][rows] = v.to(out[k].dtype)
        return out

    def mixed(self, seq: Tensor, off: Tensor, window: int, gen: torch.Generator) -> dict[str, Tensor]:
        """Upper/lower-body mixing: windows of ``seq`` from ``off`` (their root, legs and
        body) with the upper body (``UPPER_BODY_JOINTS``' local rotations) of other windows
        drawn as ``sample`` draws, posed on ``seq``'s skeleton. The sensors are synthesised
        anew from the mixed motion (``seq``'s acceleration stencil, a fresh draw of the
        corruption model) and the targets come from the same poses, so a mixed window is a
        new, physically consistent motion, not a splice of recorded signals."""
        if not hasattr(self, "local"):
            raise RuntimeError("body mixing needs WindowData(..., poses=True)")
        donor = torch.multinomial(self.weights, len(seq), replacement=True, generator=gen)
        room = (self.lens[donor] - window + 1).clamp(min=1).double()
        d_off = (torch.rand(len(seq), generator=gen, dtype=torch.float64) * room).long()
        idx, mask = self._frames(seq, off, window)
        d_idx, d_mask = self._frames(donor, d_off, window)
        local = self.local[idx].clone()                      # (n, W, 24, 4)
        up = list(UPPER_BODY_JOINTS)
        local[:, :, up] = self.local[d_idx][:, :, up]
        glob, pos = K.forward_kinematics(R.quat_to_matrix(local), self.rest[seq][:, None],
                                         self.root_pos[idx])
        sensors = [sensor_inputs(glob[i], pos[i], self.acc_n[int(s)], CorruptionConfig(), gen)
                   for i, s in enumerate(seq)]
        p, r = root_frame_targets(glob, pos)
        out = {"x": torch.stack([norm.x for _, _, norm in sensors]), "pos": p, "rot": r,
               "mask": mask & d_mask, "initial_pose": r[:, 0].unflatten(-1, (3, 3))}
        if self.root is not None:   # the peer's root sensor, from the same synthesised IMUs
            out["root"] = torch.stack([root_sensor(ori, acc) for ori, acc, _ in sensors])
        return out

    def _frames(self, seq: Tensor, off: Tensor, window: int) -> tuple[Tensor, Tensor]:
        """Flat frame indices (n, window) of windows at ``off`` (held at the last frame past
        a clip's end) and the mask of the real ones."""
        last = (self.lens[seq] - 1)[:, None]
        t = off[:, None] + torch.arange(window)
        return self.starts[seq][:, None] + torch.minimum(t, last), t <= last

    def windows(self, seq: Tensor, off: Tensor, window: int,
                speed: Tensor | None = None) -> dict[str, Tensor]:
        last = (self.lens[seq] - 1)[:, None]
        if speed is None:
            idx, mask = self._frames(seq, off, window)
            x, pos, rot = self.x[idx], self.pos[idx], self.rot[idx]
            root = None if self.root is None else self.root[idx]
        else:
            x, root, pos, rot, mask = self._time_warped(seq, off, window, speed, last)
        extra = {} if root is None else {"root": root}
        return {"x": x, **extra, "pos": pos, "rot": rot, "mask": mask,
                "measurements": self.meas[seq], "skeleton": self.skel[seq],
                "initial_pose": rot[:, 0].unflatten(-1, (3, 3))}

    def _time_warped(self, seq, off, window, speed, last):
        """Playback-speed augmentation: the clip resampled at ``speed`` x real time. Frames
        are interpolated linearly (60 Hz steps are small, so rotation matrices stay within a
        fraction of a percent of orthonormal) and root-relative accelerations scale by
        speed^2, which is exactly what synthesising the IMUs from the resampled motion gives.
        The first frame is a stored one, so the initial pose is exact."""
        t = off[:, None].double() + torch.arange(window, dtype=torch.float64) * speed[:, None]
        mask = t <= last
        t = torch.minimum(t, last.double())
        i0 = t.floor().long()
        i1 = torch.minimum(i0 + 1, last)
        w = (t - i0).float()
        base = self.starts[seq][:, None]
        lerp = lambda a: torch.lerp(a[base + i0], a[base + i1], w.view(*w.shape, *[1] * (a.dim() - 1)))
        x = lerp(self.x)
        x[..., :3] *= (speed.float() ** 2).view(-1, 1, 1, 1)
        root = None
        if self.root is not None:
            root = lerp(self.root)
            root[..., :3] *= (speed.float() ** 2).view(-1, 1, 1)
        return x, root, lerp(self.pos), lerp(self.rot), mask

    def fixed_windows(self, n: int, window: int, seed: int) -> dict[str, Tensor]:
        """The same ``n`` windows every time (validation)."""
        return self.sample(n, window, torch.Generator().manual_seed(seed))
