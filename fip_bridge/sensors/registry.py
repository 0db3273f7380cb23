"""The sensor inputs: the built-in ones and third-party plugins, found by name.

An input is an :class:`InputSpec`: its sans-I/O parser class, its transport coroutine
``async def run(config, on_samples, stop)`` and the conventions it declares. Plugins register
through the entry-point group ``fip_bridge.inputs``: each entry point names an ``InputSpec``
(or a callable returning one), e.g. in a plugin's ``pyproject.toml``::

    [project.entry-points."fip_bridge.inputs"]
    my-input = "my_package.module:INPUT"

A plugin cannot replace a built-in name; a plugin that fails to load is skipped with a warning,
so one broken package never stops the server.

Each input declares its options (:class:`Option`: a checker, a default, a help line), so a
config file or ``--input TYPE:key=value`` is checked where it is read, by the input that owns
the key: a serial ``port`` is a device path, a UDP ``port`` a number. :func:`check_input`
turns a raw table into the transport's config or raises ``ValueError`` with a one-line fix.
Keys every input takes: ``type``, ``name``, ``conventions`` (a table of ``Conventions``
fields) and ``performer`` (who zero-config site assignment gives this input's sensors to).
A plugin without ``options`` takes any keys (its transport checks them).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, fields
from typing import Awaitable, Callable

from ..options import (Option, check_options, device_path, host_address, load_plugins, lookup,
                       number, port_number, text)
from . import transports
from .wire.conventions import Conventions
from .wire.fipudp import FipUdpParser
from .wire.osc import OscParser
from .wire.serial_frame import FrameParser
from .wire.serial_line import LineParser
from .wire.slimevr import SlimeVRParser
from .wire.slimevr_accel import (ACC_FRAMES, DEFAULT_IMU_ROTATION, check_acc_frame,
                                 check_imu_rotation)

GROUP = "fip_bridge.inputs"
log = logging.getLogger(__name__)


def conventions_table(v):
    if not isinstance(v, dict):
        raise ValueError("expected a table of Conventions fields "
                         f"({', '.join(f.name for f in fields(Conventions))})")
    try:
        Conventions(**v)
    except TypeError:
        raise ValueError(f"unknown field in {sorted(v)}; known: "
                         f"{', '.join(f.name for f in fields(Conventions))}") from None
    return v


SLIMEVR_OPTIONS = {   # the acceleration frame by firmware: wire/slimevr_accel.py
    "acc_frame": Option(check_acc_frame, "auto", f"{'|'.join(ACC_FRAMES)}: the frame trackers "
                        "send acceleration in (auto: released firmware below protocol 22, "
                        "firmware master from 22)"),
    "imu_rotation": Option(check_imu_rotation, DEFAULT_IMU_ROTATION,
                           "the boards' IMU_ROTATION, DEG_0/90/180/270 as 0/90/180/270"),
}

COMMON_OPTIONS = {
    "name": Option(text, help="the instance name samples carry (default: the type)"),
    "conventions": Option(conventions_table, help="override the format's declared conventions"),
    "performer": Option(number(0, 2 ** 31 - 1, integer=True), 0,
                        "the performer zero-config site assignment gives these sensors to"),
}


@dataclass(frozen=True)
class InputSpec:
    name: str
    parser: type                   # feed(data, t_recv) -> list[SensorSample], stats, outgoing()
    run: Callable[..., Awaitable[None]]  # async run(config, on_samples, stop)
    conventions: Conventions | None  # None: the input produces model-frame samples itself
    description: str = ""
    defaults: dict = field(default_factory=dict)  # config defaults (port, baudrate, ...)
    options: dict[str, Option] | None = None       # None: any keys (plugins)
    network: bool = False          # listens on a socket devices reach (the startup lines say where)


def check_input(d: dict, spec: InputSpec) -> dict:
    """A raw ``[[input]]`` table -> the transport's config: known keys, checked values and the
    defaults filled in. Raises ``ValueError("key: what is expected")``."""
    if spec.options is None:
        return {**spec.defaults, **d}
    out = {**spec.defaults, **check_options(d, {**COMMON_OPTIONS, **spec.options},
                                            f"input {spec.name!r}")}
    out["type"] = d["type"]
    return out


def describe_options(spec: InputSpec) -> str:
    """``port=9770 host=0.0.0.0 ...``: an input's options and defaults, for help and errors."""
    if spec.options is None:
        return "(plugin: see its documentation)"
    return " ".join(f"{k}={'...' if o.default is None else o.default}"
                    for k, o in spec.options.items())


def _builtin() -> dict[str, InputSpec]:
    def serial_input(name, parser, description):
        opts = {"port": Option(device_path, help="the serial device, e.g. /dev/ttyUSB0 or COM3",
                               required=True),
                "baudrate": Option(number(300, 4_000_000, integer=True), 115200, "bits/s"),
                "reconnect_s": Option(number(0.05, 60), 0.5, "seconds between reopen tries")}
        return InputSpec(name, parser, transports.serial_transport(parser), parser.conventions,
                         description, {"baudrate": 115200}, opts)

    def udp_input(name, parser, port, description, per_peer=False, extra=None):
        host = transports.sensor_host()
        opts = {"port": Option(port_number, port, "the UDP port to listen on"),
                "host": Option(host_address, host, "listen address (default: every interface, "
                               "so devices on the LAN reach it; 127.0.0.1: this machine only)"),
                "recv_buffer": Option(number(1 << 16, 1 << 28, integer=True),
                                      transports.RECV_BUFFER, "bytes asked for the kernel's "
                                      "receive buffer (Linux caps it at net.core.rmem_max)"),
                **(extra or {})}
        return InputSpec(name, parser, transports.udp_transport(parser, port, per_peer),
                         parser.conventions, description, {"host": host, "port": port}, opts,
                         network=True)

    specs = [
        serial_input("serial", LineParser, "serial lines: site,qw,qx,qy,qz,ax,ay,az[,t_ms]"),
        serial_input("serial-frame", FrameParser, "framed binary serial protocol with CRC-16"),
        udp_input("udp", FipUdpParser, 9770, "fip-bridge UDP packet, 1-6 sensors"),
        udp_input("slimevr", SlimeVRParser, 6969, "SlimeVR trackers (UDP)", per_peer=True,
                  extra=SLIMEVR_OPTIONS),
        udp_input("osc", OscParser, 9771, "OSC /fip/<performer>/<site>"),
    ]
    return {s.name: s for s in specs}


_cache: dict[str, InputSpec] | None = None


def _load() -> dict[str, InputSpec]:
    global _cache
    if _cache is None:
        _cache = load_plugins(GROUP, _builtin(), InputSpec, "input", log)
    return _cache


def available_inputs() -> list[str]:
    return sorted(_load())


def get_input(name: str) -> InputSpec:
    return lookup(_load(), name, "input")


def reload() -> None:
    """Forget the cache (after installing a plugin in a running process, and for tests)."""
    global _cache
    _cache = None
