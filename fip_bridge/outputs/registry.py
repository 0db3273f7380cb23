"""The outputs, found by name, as the sensor inputs are (``sensors/registry.py``).

An output is an :class:`OutputSpec`: its name, its options (checked where the config is
read) and ``async open(config, t0) -> Output``; every ``Output`` has the same three methods:

- ``submit(pose, info, t) -> bool``: one performer's pose (``PerformerPose``), that performer
  (``PerformerInfo``: name, body, rest offsets) and the server clock in seconds; False when
  its rate cap held the frame back;
- ``describe() -> str``: where it sends, for the startup lines;
- ``close()``.

``t0`` is the server clock at start (VMC's ``/VMC/Ext/T`` counts from it). A new target
(Godot, Unreal Live Link) is one module with an encoder and one ``OutputSpec``: registered
here, or from a plugin through the entry-point group ``fip_bridge.outputs``. Coordinate
conventions per target are the table in ``conventions.py``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Awaitable, Callable

from ..options import (Option, boolean, check_options, host_address, load_plugins, lookup, number,
                       port_number)

GROUP = "fip_bridge.outputs"
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class OutputSpec:
    name: str
    description: str
    options: dict[str, Option]
    open: Callable[[dict, float], Awaitable[object]]   # async open(config, t0) -> Output


def _performer_option():
    return Option(number(0, 2 ** 31 - 1, integer=True), 0, "the performer it sends")


def _rate_option():
    return Option(number(1, 1000), 60.0, "the most frames per second it sends")


async def _open_vmc(c: dict, t0: float):
    from .vmc import VMCOutput
    return await VMCOutput.open(c["host"], c["port"], c["rate_hz"], t0, c["bone_positions"])


async def _open_vrchat(c: dict, t0: float):
    from .vrchat import VRChatOutput
    return await VRChatOutput.open(c["host"], c["port"], c["rate_hz"], c["head"], c["bundle"],
                                   c["trackers"])


def _bone_positions(v):
    from .vmc import check_bone_positions
    return check_bone_positions(v)


def _trackers(v):
    from .vrchat import check_trackers
    return check_trackers(v)


def _builtin() -> dict[str, OutputSpec]:
    from .vmc import VMC_HOST, VMC_PORT
    from .vrchat import DEFAULT_TRACKERS, VRCHAT_HOST, VRCHAT_PORT
    return {s.name: s for s in (
        OutputSpec("vmc", "VMC protocol (OSC/UDP) to VSeeFace, Warudo, VNyan, EVMC4U", {
            "host": Option(host_address, VMC_HOST, "the receiver's address"),
            "port": Option(port_number, VMC_PORT, "the receiver's port (VMC: 39539)"),
            "rate_hz": _rate_option(), "performer": _performer_option(),
            "bone_positions": Option(_bone_positions, "performer",
                                     "performer: every bone at the performer's rest offset; "
                                     "hips: only Hips (EVMC4U: untick Bone Position Synchronize)"),
        }, _open_vmc),
        OutputSpec("vrchat", "VRChat OSC trackers", {
            "host": Option(host_address, VRCHAT_HOST, "VRChat's address"),
            "port": Option(port_number, VRCHAT_PORT, "VRChat's OSC port (9000)"),
            "rate_hz": _rate_option(), "performer": _performer_option(),
            "head": Option(boolean, True, "send /tracking/trackers/head: VRChat aligns the "
                           "trackers' space to the headset (false: trackers only)"),
            "bundle": Option(boolean, False, "OSC bundles instead of one message a datagram"),
            "trackers": Option(_trackers, DEFAULT_TRACKERS,
                               "body parts of trackers 1..8, a list or joined by '+'"),
        }, _open_vrchat),
    )}


_cache: dict[str, OutputSpec] | None = None


def _load() -> dict[str, OutputSpec]:
    global _cache
    if _cache is None:
        _cache = load_plugins(GROUP, _builtin(), OutputSpec, "output", log)
    return _cache


def available_outputs() -> list[str]:
    return sorted(_load())


def get_output(name: str) -> OutputSpec:
    return lookup(_load(), name, "output")


def check_output(d: dict) -> dict:
    """A raw ``[[output]]`` table -> its checked config (defaults filled in, ``type`` kept);
    ``KeyError`` for an unknown type, ``ValueError("key: ...")`` for a bad option."""
    spec = get_output(d["type"])
    out = check_options({k: v for k, v in d.items() if k != "name"},
                        spec.options, f"output {spec.name!r}")
    out["type"] = d["type"]
    if "name" in d:
        out["name"] = d["name"]
    return out
