"""An emulated set of SlimeVR trackers, as a separate process, written from the tracker
firmware's source (SlimeVR-Tracker-ESP) and SlimeVR-Server's reading of it, never from
fip-bridge's parser: it imports nothing from fip_bridge and holds its own numbers.

- every packet: i32 type, i64 packet number (+1 per packet per tracker);
- 3 handshake: i32 board, i32 IMU, i32 MCU, 3 x i32 IMU info, i32 protocol version (the
  firmware's PROTOCOL_VERSION), u8 length + firmware version string, 6-byte MAC; repeated
  until the server answers with a packet whose first byte is 3 and that holds "Hey OVR =D"
  (``src/network/connection.cpp``: ``sendTrackerDiscovery``, ``searchForServer``);
- 15 sensor info: u8 sensor id, u8 state, u8 IMU type, u16 config, u8 rest calibration,
  u8 sensor position, u8 data type (``src/network/packets.h``: ``SensorInfoPacket``), the
  position numbered as ``src/sensors/sensorposition.h`` does (SENSOR_POSITION below);
- 22 feature flags (protocol 22 only): the tracker's flags; a server that answers with its
  own 22 and bit 0 set accepts bundles (100: repeated u16 length + packet without number);
- 17 rotation: u8 sensor id, u8 data type 1, f32 x y z w, u8 accuracy; 4 acceleration:
  f32 x y z (m/s^2, gravity-free), u8 sensor id. Both as ``src/sensors/sensor.cpp`` makes
  them (:func:`firmware_wire`): the rotation sent is ``r * o`` with ``o`` the board's
  ``sensorOffset`` (a turn about Z by IMU_ROTATION), the acceleration the IMU-axes one as read
  (protocol 21, released firmware) or ``o a o^-1`` (protocol 22, firmware master);
- the server's heartbeat (type 1) is answered with a heartbeat (type 0).

Motion (known, so tests can check it): tracker k turns about a fixed axis by
``0.5 sin(2 pi 0.7 t + k)`` rad and moves along a fixed world axis by
``0.05 sin(2 pi 1.1 t + k)`` m, in a right-handed Z-up world; :func:`state` gives the
orientation of the tracker's rotation frame (-> world, xyzw) and the world acceleration.

    python tests/slimevr_emulator.py --server 127.0.0.1:6969 --protocol 22 --seconds 10
"""

from __future__ import annotations

import argparse
import math
import signal
import socket
import struct
import sys
import time

# SlimeVR-Tracker-ESP src/sensors/sensorposition.h, enum class SensorPosition (the ids
# SlimeVR-Server's TrackerPosition.getById reads, TrackerPosition.kt).
SENSOR_POSITION = {
    "POSITION_NO": 0, "POSITION_HEAD": 1, "POSITION_NECK": 2, "POSITION_UPPER_CHEST": 3,
    "POSITION_CHEST": 4, "POSITION_WAIST": 5, "POSITION_HIP": 6,
    "POSITION_LEFT_UPPER_LEG": 7, "POSITION_RIGHT_UPPER_LEG": 8,
    "POSITION_LEFT_LOWER_LEG": 9, "POSITION_RIGHT_LOWER_LEG": 10,
    "POSITION_LEFT_FOOT": 11, "POSITION_RIGHT_FOOT": 12,
    "POSITION_LEFT_LOWER_ARM": 13, "POSITION_RIGHT_LOWER_ARM": 14,
    "POSITION_LEFT_UPPER_ARM": 15, "POSITION_RIGHT_UPPER_ARM": 16,
    "POSITION_LEFT_HAND": 17, "POSITION_RIGHT_HAND": 18,
    "POSITION_LEFT_SHOULDER": 19, "POSITION_RIGHT_SHOULDER": 20,
    "POSITION_LEFT_THUMB_PROXIMAL": 21, "POSITION_RIGHT_THUMB_PROXIMAL": 36,
    "POSITION_RIGHT_LITTLE_DISTAL": 50,
}
# The six trackers a FIP set is: tracker k announces ORDER[k].
ORDER = ("POSITION_HEAD", "POSITION_HIP", "POSITION_LEFT_LOWER_ARM", "POSITION_RIGHT_LOWER_ARM",
         "POSITION_LEFT_LOWER_LEG", "POSITION_RIGHT_LOWER_LEG")
# SlimeVR-Tracker-ESP src/consts.h: IMU_ROTATION values (radians about Z); boards default DEG_270.
DEG = {"DEG_0": 0.0, "DEG_90": -math.pi / 2, "DEG_180": math.pi, "DEG_270": math.pi / 2}
HEAD = struct.Struct(">iq")


def quat_rotate(q, v):
    """Rotate v by the unit quaternion q = (x, y, z, w): q v q^-1 (the firmware's
    ``Quat::sandwich``, lib/math/quat.cpp)."""
    x, y, z, w = q
    tx, ty, tz = 2 * (y * v[2] - z * v[1]), 2 * (z * v[0] - x * v[2]), 2 * (x * v[1] - y * v[0])
    return (v[0] + w * tx + y * tz - z * ty, v[1] + w * ty + z * tx - x * tz,
            v[2] + w * tz + x * ty - y * tx)


def quat_mul(a, b):
    """Hamilton product a * b of (x, y, z, w) quaternions (the firmware's ``Quat::operator*``)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by + ay * bw + az * bx - ax * bz,
            aw * bz + az * bw + ax * by - ay * bx, aw * bw - ax * bx - ay * by - az * bz)


def sensor_offset(imu_rotation: str):
    """``Quat(Vector3(0, 0, 1), IMU_ROTATION)`` (src/sensors/sensor.h)."""
    a = DEG[imu_rotation]
    return (0.0, 0.0, math.sin(a / 2), math.cos(a / 2))


def firmware_wire(q_frame, acc_frame, protocol: int, imu_rotation: str = "DEG_270"):
    """What the firmware puts on the wire for a tracker whose rotation frame is at ``q_frame``
    (-> world) with acceleration ``acc_frame`` in that frame: the fusion's ``r`` (IMU -> world)
    is ``q_frame o^-1`` and the IMU reads ``o acc o^-1``; ``setFusedRotation`` sends ``r * o``,
    ``setAcceleration`` sends the IMU reading as is (protocol 21) or ``o a o^-1`` (22)."""
    o = sensor_offset(imu_rotation)
    o_inv = (-o[0], -o[1], -o[2], o[3])
    r = quat_mul(q_frame, o_inv)
    a_imu = quat_rotate(o, acc_frame)
    return quat_mul(r, o), (a_imu if protocol < 22 else quat_rotate(o, a_imu))


def state(k: int, t: float):
    """-> (orientation xyzw of the tracker's rotation frame -> Z-up world, world acceleration
    m/s^2, the acceleration in the rotation's frame m/s^2) of tracker k at time t."""
    axis = (math.sin(k + 1.0), math.cos(2.0 * k + 1.0), 0.6)
    n = math.sqrt(sum(a * a for a in axis))
    axis = tuple(a / n for a in axis)
    ang = 0.5 * math.sin(2 * math.pi * 0.7 * t + k)
    s = math.sin(ang / 2)
    q = (axis[0] * s, axis[1] * s, axis[2] * s, math.cos(ang / 2))
    w = 2 * math.pi * 1.1
    mag = -0.05 * w * w * math.sin(w * t + k)            # d^2/dt^2 of 0.05 sin(w t + k)
    along = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))[k % 3]
    acc_world = tuple(mag * a for a in along)
    inv = (-q[0], -q[1], -q[2], q[3])
    return q, acc_world, quat_rotate(inv, acc_world)


def sequence_state(k: int, t: float, delay: float, window: float):
    """``--sequence``: tracker k lies still except in its own window, [delay + k window,
    delay + (k + 1) window), where it turns about its Z by 0.8 sin(2 pi u) rad (u the
    fraction of the window gone): one sensor at a time, for interactive assignment."""
    u = (t - delay - k * window) / window
    ang = 0.8 * math.sin(2 * math.pi * u) if 0.0 <= u < 1.0 else 0.0
    return (0.0, 0.0, math.sin(ang / 2), math.cos(ang / 2)), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)


def handshake(number: int, mac: bytes, protocol: int, firmware: str) -> bytes:
    fw = firmware.encode()
    return (HEAD.pack(3, number) + struct.pack(">7i", 4, 8, 2, 0, 0, 0, protocol)
            + bytes((len(fw),)) + fw + mac)


def sensor_info(number: int, sensor_id: int, position: int, tps: bool = False) -> bytes:
    """``tps``: master's packet also ends with two f32 rates (``SensorInfoPacket``)."""
    return (HEAD.pack(15, number) + struct.pack(">BBBHBBB", sensor_id, 1, 8, 0, 1, position, 1)
            + (struct.pack(">ff", 100.0, 100.0) if tps else b""))


def rotation_body(sensor_id: int, q) -> bytes:
    return struct.pack(">i", 17) + struct.pack(">BBffffB", sensor_id, 1, *q, 0)


def acceleration_body(sensor_id: int, acc) -> bytes:
    return struct.pack(">i", 4) + struct.pack(">fff", *acc) + bytes((sensor_id,))


def numbered(number: int, body: bytes) -> bytes:
    """A packet body (i32 type + payload) with its packet number put in after the type."""
    return body[:4] + struct.pack(">q", number) + body[4:]


def bundle(number: int, bodies) -> bytes:
    return HEAD.pack(100, number) + b"".join(struct.pack(">H", len(b)) + b for b in bodies)


class Tracker:
    def __init__(self, k: int, server, protocol: int, bundles: bool, position: str | None,
                 sequence: tuple[float, float] | None = None, imu_rotation: str = "DEG_270"):
        self.imu_rotation = imu_rotation
        self.sequence = sequence
        self.k, self.server, self.protocol = k, server, protocol
        self.want_bundles, self.bundles = bundles and protocol >= 22, False
        self.position = position
        self.mac = bytes((0x02, 0, 0, 0, 0, k + 1))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.number = 0
        self.connected = False

    def next(self) -> int:
        self.number += 1
        return self.number

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, self.server)

    def receive(self) -> None:
        while True:
            try:
                data = self.sock.recv(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:   # ICMP refusal while the server is not up yet
                return
            if data[:1] == b"\x03" and b"Hey OVR =D" in data:
                if not self.connected:
                    self.connected = True
                    code = SENSOR_POSITION[self.position or "POSITION_NO"]
                    self.send(sensor_info(self.next(), 0, code, tps=self.protocol >= 22))
                    if self.protocol >= 22:   # tell the server what this firmware can do
                        self.send(HEAD.pack(22, self.next()) + b"\x01")
            elif len(data) >= 12 and HEAD.unpack_from(data)[0] == 1:
                self.send(HEAD.pack(0, self.next()))
            elif len(data) >= 13 and HEAD.unpack_from(data)[0] == 22:
                self.bundles = self.want_bundles and bool(data[12] & 1)

    def step(self, t: float) -> None:
        self.receive()
        if not self.connected:
            self.send(handshake(0, self.mac, self.protocol, f"0.{self.protocol - 14}.0-emu"))
            return
        q, _, acc = (state(self.k, t) if self.sequence is None
                     else sequence_state(self.k, t, *self.sequence))
        q, acc = firmware_wire(q, acc, self.protocol, self.imu_rotation)
        bodies = (rotation_body(0, q), acceleration_body(0, acc))
        if self.bundles:
            self.send(bundle(self.next(), bodies))
        else:
            for b in bodies:
                self.send(numbered(self.next(), b))


def main() -> None:
    ap = argparse.ArgumentParser(description="emulated SlimeVR trackers")
    ap.add_argument("--server", default="127.0.0.1:6969")
    ap.add_argument("--protocol", type=int, default=22)
    ap.add_argument("--trackers", type=int, default=6)
    ap.add_argument("--no-bundles", action="store_true")
    ap.add_argument("--no-positions", action="store_true", help="announce no body position")
    ap.add_argument("--positions", help="comma-separated SENSOR_POSITION names, tracker k "
                    "announcing the k-th (default: the six of ORDER)")
    ap.add_argument("--sequence", type=float, nargs=2, metavar=("DELAY", "WINDOW"),
                    help="move one tracker at a time (tracker k in [DELAY + k WINDOW, +WINDOW))")
    ap.add_argument("--imu-rotation", choices=sorted(DEG), default="DEG_270",
                    help="the boards' IMU_ROTATION (firmware default DEG_270)")
    ap.add_argument("--rate", type=float, default=60.0)
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args()
    host, _, port = args.server.rpartition(":")
    order = args.positions.split(",") if args.positions else ORDER
    trackers = [Tracker(k, (host, int(port)), args.protocol, not args.no_bundles,
                        None if args.no_positions else order[k % len(order)],
                        tuple(args.sequence) if args.sequence else None, args.imu_rotation)
                for k in range(args.trackers)]
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))   # say how it went when stopped
    t0, n = time.monotonic(), 0
    try:
        while time.monotonic() - t0 < args.seconds:
            t = time.monotonic() - t0
            for tr in trackers:
                tr.step(t)
            n += 1
            time.sleep(max(0.0, t0 + n / args.rate - time.monotonic()))
    finally:
        print(" ".join(f"{'connected' if tr.connected else 'unanswered'}"
                       f"{'+bundles' if tr.bundles else ''}" for tr in trackers), flush=True)


if __name__ == "__main__":
    main()
