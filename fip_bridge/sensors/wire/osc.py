"""OSC input: one message per sensor sample, alone or in bundles (nested bundles too).

    /fip/<performer>/<site>  qw qx qy qz ax ay az [t]

Arguments are OSC floats, doubles or ints; ``t`` is the sender's clock in seconds (without it
the receive time; bundle time tags are ignored: senders set them to "immediately").
``<performer>`` is 1-32 of ``[A-Za-z0-9_-]``; ``<site>`` a name from ``SENSOR_SITES`` or a
sensor id 0-255 (``conventions.device_name``); ``SensorSample.device`` is ``"<performer>/<site>"``.
Conventions as the serial and UDP inputs: quaternion w first, sensor -> Z-up world,
acceleration gravity-free in the sensor frame, m/s^2. Other addresses are counted and ignored,
so the same port can carry other traffic.

Decoding is this module's own bounded parser (:func:`decode`), not python-osc's: one pass,
every size checked against what is left, at most ``MAX_DEPTH`` nested bundles and
``MAX_ELEMENTS`` messages per datagram, so no datagram can make it loop or raise (python-osc
1.10 loops forever on a negative bundle element size). python-osc only builds packets.

Two commands share the address space, so a show controller can drive calibration:

    /fip/<performer>/calibrate  [pose "tpose"|"npose"] [countdown_s] [hold_s]
    /fip/<performer>/yaw_reset

They are recorded as ``OscCommand``s (``commands()`` hands them over, like ``outgoing()``).
Wrong argument types or counts, negative or non-finite times are counted as malformed and
dropped here; the server maps ``<performer>`` as it maps that performer's sensors and checks
the pose name and times against the protocol (``outputs.protocol``, a layer above this one).
"""

from __future__ import annotations

import math
import re
import struct
from typing import NamedTuple

from ...body.joints import SENSOR_INDEX
from ..sample import SensorSample
from .conventions import Conventions, WireParser, device_name

MAX_DATAGRAM = 4096
PREFIX = "/fip/"
_ADDRESS = re.compile(r"/fip/([A-Za-z0-9_-]{1,32})/([A-Za-z0-9_]{1,32})")
COMMANDS = ("calibrate", "yaw_reset")   # not sensor site names, so no address is ambiguous
MAX_COMMANDS = 64                       # held until ``commands()``; the oldest dropped beyond
MAX_DEPTH = 8                           # bundles inside bundles
MAX_ELEMENTS = 256                      # messages in one datagram (a full one holds ~60)
BUNDLE = b"#bundle\0"


class OscCommand(NamedTuple):
    """A decoded command; ``None`` times mean the protocol's defaults."""
    performer: str                      # the address token, as in ``"<performer>/<site>"``
    kind: str                           # "calibrate" | "yaw_reset"
    pose: str = "tpose"
    countdown_s: float | None = None
    hold_s: float | None = None


class OscParser(WireParser):
    name = "osc"
    conventions = Conventions(quat_order="wxyz", world="zup", acc_frame="sensor",
                              acc_units="m/s^2", gravity_included=False)

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self._commands: list[OscCommand] = []

    def commands(self) -> list[OscCommand]:
        """The commands decoded since the last call (and forget them)."""
        out, self._commands = self._commands, []
        return out

    def feed(self, data: bytes, t_recv: float) -> list[SensorSample]:
        self.stats["packets"] += 1
        if len(data) > MAX_DATAGRAM:
            self._malformed("too_large")
            return []
        try:
            messages = decode(data)
        except OscError as e:
            self._malformed(e.reason)
            return []
        out = []
        for address, params in messages:
            s = self._message(address, params, t_recv)
            if s is not None:
                out.append(s)
        return out

    def _message(self, address, params, t_recv: float) -> SensorSample | None:
        if not isinstance(address, str) or not address.startswith(PREFIX):
            self._count("ignored_addresses")
            return None
        m = _ADDRESS.fullmatch(address)
        if m is None:
            self._malformed("bad_address")
            return None
        performer, site = m.groups()
        if site in COMMANDS:
            self._command(performer, site, params)
            return None
        if site not in SENSOR_INDEX:
            if not (site.isdigit() and len(site) <= 3 and int(site) <= 255):
                self._malformed("bad_site")
                return None
            site = device_name(int(site))
        if len(params) not in (7, 8) or not all(
                isinstance(p, (int, float)) and not isinstance(p, bool) for p in params):
            self._malformed("bad_arguments")
            return None
        v = [float(p) for p in params]
        t = t_recv
        if len(v) == 8:
            if not (math.isfinite(v[7]) and v[7] >= 0.0):
                self._malformed("bad_time")
                return None
            t = v[7]
        return self._sample(f"{performer}/{site}", *v[:7], t)

    def _command(self, performer: str, kind: str, params) -> None:
        args = list(params)
        pose = "tpose"
        if kind == "calibrate" and args and isinstance(args[0], str):
            pose = args.pop(0)[:16]  # the server checks the name (and the times' ranges)
        times = [float(a) for a in args if isinstance(a, (int, float)) and not isinstance(a, bool)]
        limit = 2 if kind == "calibrate" else 0
        if len(times) != len(args) or len(times) > limit or not all(
                math.isfinite(x) and x >= 0.0 for x in times):
            self._malformed("bad_command")
            return
        times += [None] * (2 - len(times))
        if len(self._commands) >= MAX_COMMANDS:
            self._commands.pop(0)
            self._count("commands_dropped")
        self._commands.append(OscCommand(performer, kind, pose, *times))
        self._count("commands")


class OscError(ValueError):
    """A datagram that is not OSC; ``reason`` is the counted drop reason."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


_FIXED = {"i": (">i", 4), "f": (">f", 4), "d": (">d", 8), "h": (">q", 8), "t": (">Q", 8),
          "c": (">i", 4), "r": (">I", 4), "m": (">I", 4)}
_CONST = {"T": True, "F": False, "N": None, "I": math.inf}


def decode(data: bytes) -> list[tuple[str, list]]:
    """One datagram -> its messages ``(address, arguments)`` in order, bundles flattened
    (time tags ignored); :class:`OscError` on anything malformed. Every read is bounded by
    the bytes left and every loop advances, so the cost is linear in ``len(data)``."""
    out: list[tuple[str, list]] = []
    _element(memoryview(bytes(data)), 0, out)
    return out


def _element(buf: memoryview, depth: int, out: list) -> None:
    if buf[:8] == BUNDLE:
        if depth >= MAX_DEPTH:
            raise OscError("bundle_too_deep")
        i = 16                                   # "#bundle\0" + the 8-byte time tag
        if len(buf) < i:
            raise OscError("truncated")
        while i < len(buf):
            if i + 4 > len(buf):
                raise OscError("truncated")
            size = int.from_bytes(buf[i:i + 4], "big", signed=True)
            i += 4
            if size <= 0 or size % 4 or size > len(buf) - i:
                raise OscError("bad_element_size")
            _element(buf[i:i + size], depth + 1, out)
            i += size
    elif buf[:1] == b"/":
        if len(out) >= MAX_ELEMENTS:
            raise OscError("too_many_messages")
        out.append(_message(buf))
    else:
        raise OscError("bad_osc")


def _string(buf: memoryview, i: int) -> tuple[str, int]:
    end = bytes(buf[i:]).find(b"\0")
    if end < 0:
        raise OscError("truncated")
    nxt = i + (end // 4 + 1) * 4                 # the NUL, padded to 4 bytes
    if nxt > len(buf):
        raise OscError("truncated")
    try:
        return bytes(buf[i:i + end]).decode("utf-8"), nxt
    except UnicodeDecodeError:
        raise OscError("bad_string") from None


def _message(buf: memoryview) -> tuple[str, list]:
    address, i = _string(buf, 0)
    if i == len(buf):
        return address, []                       # no type tags: an old sender, no arguments
    tags, i = _string(buf, i)
    if not tags.startswith(","):
        raise OscError("bad_type_tags")
    args: list = []
    for tag in tags[1:]:
        if tag in _FIXED:
            fmt, n = _FIXED[tag]
            if i + n > len(buf):
                raise OscError("truncated")
            args.append(struct.unpack_from(fmt, buf, i)[0])
            i += n
        elif tag in _CONST:
            args.append(_CONST[tag])
        elif tag in "sS":
            v, i = _string(buf, i)
            args.append(v)
        elif tag == "b":
            if i + 4 > len(buf):
                raise OscError("truncated")
            n = int.from_bytes(buf[i:i + 4], "big", signed=True)
            i += 4
            if n < 0 or i + n > len(buf):
                raise OscError("bad_blob_size")
            args.append(bytes(buf[i:i + n]))
            i += (n + 3) // 4 * 4
        else:                                    # arrays "[...]" and unknown tags: not ours
            raise OscError("bad_type_tag")
    if i != len(buf):
        raise OscError("trailing_bytes")
    return address, args


def encode_bundle(performer: str, sensors, t: float | None = None) -> bytes:
    """One bundle of ``(site, (w, x, y, z), (ax, ay, az))`` messages (python-osc builders)."""
    from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
    from pythonosc.osc_message_builder import OscMessageBuilder

    bundle = OscBundleBuilder(IMMEDIATELY)
    for site, q, a in sensors:
        msg = OscMessageBuilder(address=f"{PREFIX}{performer}/{site}")
        for v in (*q, *a):
            msg.add_arg(float(v), "f")
        if t is not None:
            msg.add_arg(float(t), "d")  # float32 seconds would lose milliseconds
        bundle.add_content(msg.build())
    return bundle.build().dgram
