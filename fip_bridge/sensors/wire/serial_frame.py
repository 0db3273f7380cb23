"""The framed binary serial protocol: fixed-point samples of 1 to 6 sensors, CRC-checked.

All fields little-endian (what MCUs are)::

    offset size
    0      2    sync A5 5A
    2      1    version = 1
    3      1    L = payload length = 5 + 15 n
    4      L    payload: u8 n (1..6), u32 t_ms (device clock, ms),
                then n times: u8 sensor id, i16 qw qx qy qz (Q14: /16384),
                              i16 ax ay az (Q7: /128 m/s^2)
    4+L    2    CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) of bytes 2 .. 4+L-1

Conventions as the line protocol (``serial_line``): BNO08x game rotation (Z-up world),
gravity-free sensor-frame acceleration. A bad CRC or an impossible header drops one byte and
the parser hunts for the next sync, so text on the same port (boot messages) is skipped.
A CRC-valid frame whose count byte disagrees with its length is dropped whole (``bad_count``).
"""

from __future__ import annotations

import binascii
import struct

from ..sample import SensorSample
from .conventions import Conventions, WireParser, device_name

SYNC = b"\xa5\x5a"
VERSION = 1
MAX_SENSORS = 6
_HEAD = struct.Struct("<BI")         # n, t_ms
_SENSOR = struct.Struct("<B7h")      # id, qw qx qy qz, ax ay az
Q_QUAT = 1.0 / 16384.0
Q_ACC = 1.0 / 128.0
MAX_FRAME = 4 + _HEAD.size + MAX_SENSORS * _SENSOR.size + 2


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (``binascii.crc_hqx`` is this polynomial, seeded with 0xFFFF)."""
    return binascii.crc_hqx(data, 0xFFFF)


class FrameParser(WireParser):
    name = "serial-frame"
    conventions = Conventions(quat_order="wxyz", world="zup", acc_frame="sensor",
                              acc_units="m/s^2", gravity_included=False)

    def __init__(self, input_name: str | None = None, conventions: Conventions | None = None):
        super().__init__(input_name, conventions)
        self._buf = bytearray()

    def reset(self) -> None:
        self._buf.clear()

    def feed(self, data: bytes, t_recv: float) -> list[SensorSample]:
        buf = self._buf
        buf += data
        out: list[SensorSample] = []
        while True:
            i = buf.find(SYNC)
            if i < 0:
                # Keep a trailing first sync byte: the frame may start there.
                skipped = len(buf) - (1 if buf[-1:] == SYNC[:1] else 0)
                if skipped:
                    self._count("skipped_bytes", skipped)
                    del buf[:skipped]
                return out
            if i:
                self._count("skipped_bytes", i)
                del buf[:i]
            if len(buf) < 4:
                return out
            ver, n_bytes = buf[2], buf[3]
            n = (n_bytes - _HEAD.size) // _SENSOR.size
            if (ver != VERSION or not 1 <= n <= MAX_SENSORS
                    or n_bytes != _HEAD.size + n * _SENSOR.size):
                self._malformed("bad_header" if ver == VERSION else "bad_version")
                del buf[:1]  # not a frame start after all: hunt again
                continue
            end = 4 + n_bytes + 2
            if len(buf) < end:
                return out
            frame = bytes(buf[:end])
            if crc16(frame[2:end - 2]) != int.from_bytes(frame[end - 2:end], "little"):
                self._malformed("bad_crc")
                del buf[:1]
                continue
            del buf[:end]
            if frame[4] != n:  # a CRC-valid frame whose count disagrees with its length
                self._malformed("bad_count")
                continue
            out.extend(self._parse_payload(frame[4:end - 2]))

    def _parse_payload(self, payload: bytes) -> list[SensorSample]:
        self.stats["packets"] += 1
        n, t_ms = _HEAD.unpack_from(payload, 0)  # feed checked that n fits len(payload)
        t = t_ms / 1000.0
        out = []
        for k in range(n):
            at = _HEAD.size + k * _SENSOR.size
            sid, qw, qx, qy, qz, ax, ay, az = _SENSOR.unpack_from(payload, at)
            s = self._sample(device_name(sid), qw * Q_QUAT, qx * Q_QUAT, qy * Q_QUAT, qz * Q_QUAT,
                             ax * Q_ACC, ay * Q_ACC, az * Q_ACC, t)
            if s is not None:
                out.append(s)
        return out


def _fixed(v: float, scale: float) -> int:
    return max(-32768, min(32767, round(v / scale)))


def encode_frame(sensors, t_ms: int) -> bytes:
    """``sensors``: 1 to 6 of ``(sensor_id, (w, x, y, z), (ax, ay, az))`` in the wire's
    conventions; values saturate at the fixed-point range."""
    sensors = list(sensors)
    if not 1 <= len(sensors) <= MAX_SENSORS:
        raise ValueError(f"a frame holds 1 to {MAX_SENSORS} sensors, got {len(sensors)}")
    payload = _HEAD.pack(len(sensors), int(t_ms) & 0xFFFFFFFF) + b"".join(
        _SENSOR.pack(sid, *(_fixed(v, Q_QUAT) for v in q), *(_fixed(v, Q_ACC) for v in a))
        for sid, q, a in sensors)
    body = bytes((VERSION, len(payload))) + payload
    return SYNC + body + crc16(body).to_bytes(2, "little")
