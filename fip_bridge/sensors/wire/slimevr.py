"""The SlimeVR tracker protocol (UDP 6969, big-endian), so existing SlimeVR trackers work.

One parser per tracker (remote address); the transport keeps them apart. Every packet starts
with i32 type and i64 packet number; a number that is not 0 and not above the last one is
dropped (SlimeVR-Server's rule; a handshake resets it). Handled packets:

- 3 handshake: i32 board, i32 IMU, i32 MCU, 3 x i32 (unused), i32 protocol version (the
  firmware's PROTOCOL_VERSION, which SlimeVR-Server calls the firmware build), u8 length +
  firmware string, 6-byte MAC. Reply: byte 3, "Hey OVR =D 5", zero-padded to
  64 bytes (as the server); from then on a heartbeat (i32 1, i64 0) every 0.5 s, which the
  tracker answers and which keeps it from timing out (3 s). Time comes from outside: ``feed``'s
  receive time and ``poll(t)``, which the transport calls a few times a second.
- 15 sensor info: u8 sensor id, u8 status, u8 IMU type, u16 sensor config, u8 rest
  calibration done, u8 sensor position (the firmware's ``SensorPosition`` numbers:
  ``slimevr_positions.py``), u8 data type; older firmware stops after the status. Acknowledged
  with i32 15, u8 id, u8 status. A position FIP uses lands in ``announced`` (device -> site),
  which zero-config site assignment reads; every position is named in ``positions``.
- 22 feature flags: answered with the server's flags (i32 22, i64 0, byte 0x03: bundles and
  compact bundles supported), after which trackers may bundle their packets.
- 17 rotation data: u8 sensor id, u8 data type (1 normal; 2 correction, ignored),
  f32 x y z w, u8 accuracy.
- 4 acceleration: f32 x y z, u8 sensor id (m/s^2, gravity removed). Its frame depends on the
  firmware and the board's IMU_ROTATION (``slimevr_accel.py``: released firmware, protocol
  <= 21, sends the IMU's axes; master, protocol 22, turns them by the mounting once more); it
  is turned into the rotation's frame as the ``acc_frame`` and ``imu_rotation`` options say
  (default: by protocol, for the firmware's default DEG_270).
- 23 rotation and acceleration: u8 sensor id, i16 x y z w / 32768, i16 ax ay az / 128.
- 100 bundle: repeated (u16 length, packet without its number); 101 bundle v2: repeated
  (u8 length, u8 type, payload).
- everything else (heartbeats 0, ping 10, battery 12, ...) is counted and ignored.

Conventions: quaternion x y z w, sensor -> Z-up world (SlimeVR-Server turns it by -90 deg about
X, as ``ZUP_TO_YUP`` does), acceleration gravity-free in the sensor frame, m/s^2. Rotation and
acceleration arrive as separate packets: a tracker that has sent acceleration gets its rotation
paired with the acceleration that follows it (the firmware sends rotation, then acceleration);
one that never has emits each rotation at once with zero acceleration.
``SensorSample.device`` is ``"<MAC>:<sensor id>"`` (the fallback id when the MAC is zero).
"""

from __future__ import annotations

import struct

from ..sample import SensorSample
from .conventions import Conventions, WireParser
from .slimevr_accel import DEFAULT_IMU_ROTATION, acc_turn, turn
from .slimevr_positions import FIP_SITES, position_name

HANDSHAKE_REPLY = (b"\x03" + b"Hey OVR =D 5").ljust(64, b"\x00")
HEARTBEAT = struct.pack(">iq", 1, 0)
HEARTBEAT_S = 0.5
SILENT_S = 30.0             # stop heartbeats to a tracker silent this long (it is gone)
FEATURES_REPLY = struct.pack(">iq", 22, 0) + b"\x03"  # bits 0, 1: bundle, compact bundle
MAX_DATAGRAM = 1472         # the MTU's worth, as SlimeVR-Server's receive buffer
_HEAD = struct.Struct(">iq")
_HANDSHAKE = struct.Struct(">iiiiiii")
_ROT = struct.Struct(">BBffffB")
_ACC = struct.Struct(">fff")
_ROTACC = struct.Struct(">B7h")

T_HANDSHAKE, T_ACC, T_SENSOR_INFO, T_FEATURES, T_ROT, T_ROTACC = 3, 4, 15, 22, 17, 23
T_BUNDLE, T_BUNDLE2 = 100, 101


class SlimeVRParser(WireParser):
    name = "slimevr"
    conventions = Conventions(quat_order="xyzw", world="zup", acc_frame="sensor",
                              acc_units="m/s^2", gravity_included=False)

    config_keys = ("acc_frame", "imu_rotation")   # input options the transport passes on

    def __init__(self, input_name: str | None = None, conventions: Conventions | None = None,
                 fallback_id: str = "tracker", acc_frame: str = "auto",
                 imu_rotation: int = DEFAULT_IMU_ROTATION):
        super().__init__(input_name, conventions)
        self.fallback_id = fallback_id
        self.acc_frame, self.imu_rotation = acc_frame, imu_rotation
        self._turn = acc_turn(acc_frame, 0, imu_rotation)   # checks both; redone per handshake
        self.mac: str | None = None          # None until the handshake
        self.firmware = ""
        self.protocol = 0                     # from the handshake; 0: not sent (old firmware)
        self.positions: dict[int, str] = {}   # sensor id -> announced body part
        self.announced: dict[str, str] = {}   # device -> FIP site, for the positions FIP uses
        self._last_number = 0
        self._acc: dict[int, tuple] = {}      # latest acceleration per sensor id
        self._pending: dict[int, tuple] = {}  # rotation waiting for its acceleration
        self._out: list[bytes] = []
        self._last_heartbeat = None
        self._last_recv = None

    def _reply(self, data: bytes) -> None:
        if len(self._out) < 16:  # bounded even if nobody collects the replies
            self._out.append(data)

    def outgoing(self) -> list[bytes]:
        out, self._out = self._out, []
        return out

    def feed(self, data: bytes, t_recv: float) -> list[SensorSample]:
        self.stats["packets"] += 1
        if len(data) < _HEAD.size:
            self._malformed("too_short")
            return []
        if len(data) > MAX_DATAGRAM:
            self._malformed("too_large")
            return []
        ptype, number = _HEAD.unpack_from(data, 0)
        if ptype == T_HANDSHAKE:
            self._handshake(data[_HEAD.size:], t_recv)
            return []
        if number != 0 and number <= self._last_number:
            self._count("out_of_order")
            return []
        self._last_number = number
        if self.mac is None:
            self._count("no_handshake")
            return []
        self._last_recv = t_recv
        self.poll(t_recv)
        out: list[SensorSample] = []
        body = memoryview(data)[_HEAD.size:]
        if ptype == T_BUNDLE:
            self._bundle(body, 2, out, t_recv)
        elif ptype == T_BUNDLE2:
            self._bundle(body, 1, out, t_recv)
        else:
            self._packet(ptype, body, out, t_recv)
        return out

    def poll(self, t: float) -> None:
        """Queue the heartbeat when one is due at time ``t`` (same clock as ``feed``)."""
        if self.mac is None or t - self._last_recv > SILENT_S:
            return
        if self._last_heartbeat is None or t - self._last_heartbeat >= HEARTBEAT_S:
            self._last_heartbeat = t
            self._reply(HEARTBEAT)

    def _handshake(self, body: bytes, t_recv: float) -> None:
        # Lenient like SlimeVR-Server: old firmware sends less; without a MAC the fallback id.
        mac = b""
        self.protocol = _HANDSHAKE.unpack_from(body)[6] if len(body) >= _HANDSHAKE.size else 0
        self._turn = acc_turn(self.acc_frame, self.protocol, self.imu_rotation)
        if len(body) > _HANDSHAKE.size:
            n = body[_HANDSHAKE.size]
            fw_end = _HANDSHAKE.size + 1 + n
            self.firmware = body[_HANDSHAKE.size + 1:fw_end].decode("ascii", "replace")
            mac = body[fw_end:fw_end + 6]
        good = len(mac) == 6 and any(mac)
        self.mac = ":".join(f"{b:02X}" for b in mac) if good else self.fallback_id
        self._last_number = 0
        self._acc.clear()
        self._pending.clear()
        self.positions.clear()
        self.announced.clear()
        self._count("handshakes")
        self._reply(HANDSHAKE_REPLY)
        self._last_heartbeat = self._last_recv = t_recv

    def _bundle(self, body: memoryview, len_size: int, out: list, t_recv: float) -> None:
        i = 0
        while i + len_size <= len(body):
            n = int.from_bytes(body[i:i + len_size], "big")
            i += len_size
            inner = body[i:i + n]
            i += n
            if len(inner) != n or n < (4 if len_size == 2 else 1):
                self._malformed("bad_bundle")
                return
            if len_size == 2:
                ptype, payload = int.from_bytes(inner[:4], "big", signed=True), inner[4:]
            else:
                ptype, payload = inner[0], inner[1:]
            if ptype in (T_BUNDLE, T_BUNDLE2, T_HANDSHAKE):
                self._malformed("bad_bundle")
                continue
            self._packet(ptype, payload, out, t_recv)

    def _packet(self, ptype: int, p: memoryview, out: list, t_recv: float) -> None:
        if ptype == T_ROT:
            if len(p) < _ROT.size:
                self._malformed("bad_rotation")
                return
            sid, kind, x, y, z, w, _acc = _ROT.unpack_from(p, 0)
            if kind != 1:
                self._count("ignored_packets")
                return
            self._rotation(sid, (x, y, z, w), out, t_recv)
        elif ptype == T_ACC:
            if len(p) < _ACC.size:
                self._malformed("bad_acceleration")
                return
            acc = self._acc_frame(_ACC.unpack_from(p, 0))
            sid = p[_ACC.size] if len(p) > _ACC.size else 0  # owoTrack omits the id
            self._acc[sid] = acc
            rot = self._pending.pop(sid, None)
            if rot is not None:
                self._emit(sid, rot, acc, out, t_recv)
        elif ptype == T_ROTACC:
            if len(p) < _ROTACC.size:
                self._malformed("bad_rotation")
                return
            sid, x, y, z, w, ax, ay, az = _ROTACC.unpack_from(p, 0)
            self._emit(sid, (x / 32768, y / 32768, z / 32768, w / 32768),
                       self._acc_frame((ax / 128, ay / 128, az / 128)), out, t_recv)
        elif ptype == T_SENSOR_INFO:
            if len(p) < 2:
                self._malformed("bad_sensor_info")
                return
            if len(p) >= 7:
                self._position(p[0], p[6])
            self._reply(struct.pack(">iBB", T_SENSOR_INFO, p[0], p[1]))
        elif ptype == T_FEATURES:
            self._reply(FEATURES_REPLY)
        else:
            self._count("ignored_packets")

    def _acc_frame(self, acc: tuple) -> tuple:
        """Acceleration in the rotation's sensor frame (the turn ``slimevr_accel`` chose)."""
        return turn(self._turn, acc)

    def _position(self, sid: int, code: int) -> None:
        part = position_name(code)
        self.positions[sid] = part
        device = f"{self.mac}:{sid}"
        if part in FIP_SITES:
            self.announced[device] = FIP_SITES[part]
        else:
            self.announced.pop(device, None)

    def _rotation(self, sid: int, rot: tuple, out: list, t_recv: float) -> None:
        if sid not in self._acc:
            self._emit(sid, rot, (0.0, 0.0, 0.0), out, t_recv)
            return
        stale = self._pending.pop(sid, None)
        if stale is not None:  # its acceleration never came: send it with the last one
            self._emit(sid, stale, self._acc[sid], out, t_recv)
        self._pending[sid] = rot

    def _emit(self, sid: int, rot: tuple, acc: tuple, out: list, t_recv: float) -> None:
        s = self._sample(f"{self.mac}:{sid}", *rot, *acc, t_recv)
        if s is not None:
            out.append(s)


# -- the tracker side, for tests and simulators ---------------------------------------------

def encode_handshake(number: int, mac: bytes, firmware: str = "fip-bridge-sim",
                     build: int = 22, board: int = 0, imu: int = 0, mcu: int = 0) -> bytes:
    """``build``: the protocol version (it decides the acceleration frame a parser with
    ``acc_frame="auto"`` assumes)."""
    fw = firmware.encode("ascii")
    return (_HEAD.pack(T_HANDSHAKE, number) + _HANDSHAKE.pack(board, imu, mcu, 0, 0, 0, build)
            + bytes((len(fw),)) + fw + bytes(mac))


def encode_rotation(number: int, sensor_id: int, xyzw, accuracy: int = 0) -> bytes:
    return _HEAD.pack(T_ROT, number) + _ROT.pack(sensor_id, 1, *xyzw, accuracy)


def encode_acceleration(number: int, sensor_id: int, acc) -> bytes:
    return _HEAD.pack(T_ACC, number) + _ACC.pack(*acc) + bytes((sensor_id,))


def encode_sensor_info(number: int, sensor_id: int, position: int, status: int = 1,
                       imu: int = 0) -> bytes:
    """Packet 15 as the firmware lays it out (``position``: a firmware ``SensorPosition``)."""
    return (_HEAD.pack(T_SENSOR_INFO, number)
            + struct.pack(">BBBHBBB", sensor_id, status, imu, 0, 0, position, 0))
