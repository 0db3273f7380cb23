"""Frame-by-frame inference and checkpoint files.

``FIPStream`` runs the same code path as ``FIP.forward`` (``FIP.encode`` once, then
``FIP.frames`` with one frame and the carried LSTM states), so a stream equals the
sequence forward to float tolerance. Batched over performers: row ``b`` of every input is
one performer. Put the model in ``eval()`` first (dropout would otherwise differ).

Checkpoints are plain ``torch.save`` dicts of tensors and plain types, read back with
``torch.load(weights_only=True)``, so opening a file never runs pickled code.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from .fip import FIP
from .transpose import TransPose

FORMAT = "fip_bridge.fip/1"
DEFAULT_CHECKPOINT = Path(__file__).parent / "data" / "default.pt"
# Architectures a checkpoint may name (a new one is added here, below which it lives).
ARCHITECTURES: dict[str, type] = {"fip": FIP, "transpose": TransPose}
_PLAIN = (str, int, float, bool, type(None))


class FIPStream:
    """``reset(measurements (B, 4), initial_pose (B, 15, 3, 3))`` then ``step(x (B, 5, 12))``
    per frame -> ``leaf_positions (B, 5, 3)``, ``joint_positions (B, 19, 3)``,
    ``global_rotations (B, 15, 3, 3)``, ``local_rotations (B, 24, 3, 3)``.

    Every streaming runner (this, ``FastFIPStream``, ``OnnxFIPStream``, the peer's) has the
    same four members: ``delay``, ``reset``, ``step`` and ``reset_rows(idx, measurements
    (k, 4), initial_pose (k, 15, 3, 3))``, which restarts performers ``idx`` alone (a
    performer who joins, recalibrates or changes body) while the other rows run on. The
    server uses nothing else."""

    delay = 0  # frames between an input and its output (a peer with future frames has > 0)

    def __init__(self, model: FIP):
        self.model = model
        self.ctx: dict[str, Tensor] | None = None
        self.state = None

    @torch.no_grad()
    def reset(self, measurements: Tensor, initial_pose: Tensor) -> dict[str, Tensor]:
        """Start (or restart) every performer: new body context, empty LSTM states."""
        self.ctx = self.model.encode(measurements, initial_pose)
        self.state = None
        return {"skeleton": self.ctx["skeleton"], "initial_leaves": self.ctx["initial_leaves"]}

    @torch.no_grad()
    def step(self, x: Tensor) -> dict[str, Tensor]:
        if self.ctx is None:
            raise RuntimeError("FIPStream.step before reset")
        if x.shape[0] != self.ctx["code"].shape[0] or x.shape[1:] != (5, 12):
            raise ValueError(f"expected x ({self.ctx['code'].shape[0]}, 5, 12), got {tuple(x.shape)}")
        out, self.state = self.model.frames(x[:, None], self.ctx, self.state)
        return {k: v[:, 0] for k, v in out.items()}

    @torch.inference_mode()  # the states may be inference tensors (a step ran in that mode)
    def reset_rows(self, idx, measurements: Tensor, initial_pose: Tensor) -> None:
        if self.ctx is None:
            raise RuntimeError("FIPStream.reset_rows before reset")
        idx = torch.as_tensor(idx, dtype=torch.long)
        b = self.ctx["code"].shape[0]
        for k, v in self.model.encode(measurements, initial_pose).items():
            self.ctx[k][idx] = v
        # LSTM states: (h, c) pairs of (layers, B * rows, H), performer-major rows
        for t in (t for pair in self.state or () for t in pair):
            t.view(t.shape[0], b, -1, *t.shape[2:])[:, idx] = 0.0


def architecture(name: str) -> type:
    """The model class a checkpoint or a training run names."""
    if name not in ARCHITECTURES:
        raise ValueError(f"unknown architecture {name!r}")
    return ARCHITECTURES[name]


def make_stream(model) -> FIPStream:
    """The streaming runner of any registered architecture: ``model.make_stream()`` if the
    architecture has its own (peers), else ``FIPStream``. All share ``reset``/``step``/``delay``."""
    return model.make_stream() if hasattr(model, "make_stream") else FIPStream(model)


def _check_plain(obj: Any, where: str) -> None:
    """Only what ``weights_only`` loading accepts back: tensors, plain scalars, containers."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            if not isinstance(k, _PLAIN):
                raise TypeError(f"{where}: key {k!r} is not a plain type")
            _check_plain(v, f"{where}[{k!r}]")
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            _check_plain(v, f"{where}[{i}]")
    elif not isinstance(obj, _PLAIN + (Tensor,)):
        raise TypeError(f"{where}: {type(obj).__name__} is not a tensor or plain type")


def save_checkpoint(path: str | Path, model: FIP, config: dict, extra: dict | None = None) -> None:
    """Write weights, the model's constructor arguments, ``config`` and ``extra``."""
    extra = {} if extra is None else extra
    _check_plain(config, "config")
    _check_plain(extra, "extra")
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    arch = next((k for k, v in ARCHITECTURES.items() if type(model) is v), None)
    if arch is None:
        raise TypeError(f"{type(model).__name__} is not a registered architecture")
    torch.save({"format": FORMAT, "arch": arch, "model_config": dict(model.config), "config": config,
                "extra": extra, "state_dict": state}, Path(path))


def load_checkpoint(path: str | Path, map_location="cpu") -> tuple[FIP, dict, dict]:
    """-> ``(model in eval mode, config, extra)``. A file holding anything but tensors and
    plain types is refused with ``ValueError``."""
    try:
        blob = torch.load(Path(path), map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as e:
        raise ValueError(f"{path}: refused, not a plain checkpoint ({e})") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise ValueError(f"{path}: not a {FORMAT} checkpoint")
    try:
        cls = architecture(blob.get("arch", "fip"))
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
    model_config = dict(blob["model_config"])
    if blob.get("arch", "fip") == "fip":  # written before the fusion switch existed: summed
        model_config.setdefault("shape_fusion", "add")
    if blob.get("arch") == "transpose":  # written before the peer read the root sensor
        model_config.setdefault("root_sensor", False)
    model = cls(**model_config)
    model.load_state_dict(blob["state_dict"])
    model.eval()
    return model, blob["config"], blob["extra"]


def resolve_checkpoint(path: str | Path) -> Path:
    """``"default"`` -> the model shipped in the package; anything else is a file path."""
    if str(path) == "default":
        if not DEFAULT_CHECKPOINT.is_file():
            raise FileNotFoundError(f"the default model is not installed ({DEFAULT_CHECKPOINT})")
        return DEFAULT_CHECKPOINT
    if not Path(path).is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    return Path(path)


def load_default(map_location="cpu") -> tuple[FIP, dict, dict]:
    """The shipped default model (see its model card, ``fip_bridge/model/MODEL_CARD.md``)."""
    return load_checkpoint(resolve_checkpoint("default"), map_location)
