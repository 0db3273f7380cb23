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

from ..body import rotations as R
from ..body.joints import POSITION_JOINTS, REGRESSED_JOINTS
from ..imu.normalization import root_sensor
from .dataset import family
from .shards import iter_sequences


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
                 family_weights: dict[str, float] | None = None, root: bool = False):
        """``root``: also keep the root sensor per frame (``root_sensor``: only the TransPose
        peer reads it; 48 bytes a frame that FIP's runs need not hold)."""
        keep_root = root
        x, root, pos, rot, meas, skel, starts, lens, fams = [], [], [], [], [], [], [], [], []
        offset = 0
        for k, seq in enumerate(iter_sequences(folder, split)):
            if max_sequences is not None and k >= max_sequences:
                break
            g = R.quat_to_matrix(torch.as_tensor(seq["global_rot"]))          # (F, 24, 3, 3)
            root_t = g[:, 0].transpose(-1, -2)
            p = torch.as_tensor(seq["joint_pos"])
            p = (root_t[:, None] @ (p - p[:, :1])[..., None])[..., 0]
            x.append(torch.as_tensor(seq["imu_norm"]))
            if keep_root:
                root.append(root_sensor(R.quat_to_matrix(torch.as_tensor(seq["imu_ori"])),
                                        torch.as_tensor(seq["imu_acc"])))
            pos.append(p[:, list(POSITION_JOINTS)])
            rot.append((root_t[:, None] @ g[:, list(REGRESSED_JOINTS)]).flatten(-2))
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
               speed_range: tuple[float, float] | None = None) -> dict[str, Tensor]:
        """``n`` windows of ``window`` frames, sequences drawn by ``weights``; with
        ``speed_range`` each window plays its clip at a log-uniform speed in that range."""
        seq = torch.multinomial(self.weights, n, replacement=True, generator=gen)
        speed = None
        if speed_range is not None:
            lo, hi = math.log(speed_range[0]), math.log(speed_range[1])
            speed = torch.exp(lo + (hi - lo) * torch.rand(n, generator=gen, dtype=torch.float64))
        span = window if speed is None else torch.ceil((window - 1) * speed).long() + 1
        room = (self.lens[seq] - span + 1).clamp(min=1).double()
        off = (torch.rand(n, generator=gen, dtype=torch.float64) * room).long()
        return self.windows(seq, off, window, speed)

    def windows(self, seq: Tensor, off: Tensor, window: int,
                speed: Tensor | None = None) -> dict[str, Tensor]:
        last = (self.lens[seq] - 1)[:, None]
        if speed is None:
            t = off[:, None] + torch.arange(window)
            mask = t <= last
            idx = self.starts[seq][:, None] + torch.minimum(t, last)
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
