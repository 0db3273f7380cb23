"""VMC protocol output (OSC over UDP) for VTuber tools: VSeeFace, Warudo, VNyan, EVMC4U.

The encoder is pure: a pose in, OSC bundles (bytes) out, built with python-osc's builders
(once per message kind: :class:`OSCTemplate`).
Per frame it sends

- ``/VMC/Ext/Root/Pos "root" px py pz qx qy qz qw``: the avatar root; it carries the
  translation (the root position less the pelvis rest offset) and no rotation, since the
  pelvis's orientation travels on ``Hips``;
- ``/VMC/Ext/Bone/Pos NAME px py pz qx qy qz qw`` for the 22 SMPL joints that have a Unity
  ``HumanBodyBones`` name: the LOCAL pose in Unity's frame, rotation relative to the T-pose
  (VRM avatars, whose bones are identity in T-pose, take it as is); position by the
  ``bone_positions`` option: ``"performer"`` (default) every bone's position is the
  performer's rest offset (SMPL proportions); ``"hips"`` only Hips carries it and every other
  bone sends (0, 0, 0), a placeholder, since the receiver's own rest offsets are unknown here;
- ``/VMC/Ext/OK loaded calibration_state calibration_mode tracking`` (the four-int form of
  VMC 2.7; older receivers read the first int) and ``/VMC/Ext/T seconds``: seconds since the
  output opened (the server's start), so the float32 keeps ~1 us precision for hours, not
  seconds-since-boot that loses it on a machine up for days.

Receivers and bone positions. EVMC4U (gpsnmeajp/EasyVirtualMotionCaptureForUnity,
``Assets/EVMC4U/ExternalReceiver.cs``) has ``BonePositionSynchronize = true`` by default and
then writes every received bone's position into the avatar (``BoneSynchronizeSingle``:
``t.localPosition = pos``; rotations always): with ``"performer"`` the avatar takes the
performer's proportions, with ``"hips"`` it collapses (every bone on its parent). No position a
sender can choose leaves a stock EVMC4U avatar as modelled unless it is the avatar's own, so
untick Bone Position Synchronize there (it then keeps its own proportions with either mode).
EVMC4U with it off, and receivers that read only the Hips position (most others, by the
project's notes), see the same in both modes. ``"performer"`` stays the default because it is the
one that leaves a stock receiver's avatar whole; ``tests/test_output_receivers.py`` applies
EVMC4U's rule to both.

Bundles are split to stay within one unfragmented UDP datagram (1472 bytes on a 1500-byte
MTU). :class:`RateCap` limits the send rate (receivers choke on a few hundred Hz); the
caller passes the clock. The transport is :class:`OSCUDPSender`, shared with VRChat.
"""

from __future__ import annotations

import asyncio
import math
import struct
from typing import Iterable

import numpy as np
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message import OscMessage
from pythonosc.osc_message_builder import OscMessageBuilder

from ..body.joints import HUMANOID_BONES, NUM_JOINTS
from .pose import CALIBRATING, DEGRADED, NOT_CALIBRATED, PerformerPose
from .protocol import convert_positions, convert_quats

VMC_HOST, VMC_PORT = "127.0.0.1", 39539
BONE_POSITIONS = ("performer", "hips")
MAX_DATAGRAM = 1472          # 1500-byte Ethernet MTU less the IPv4 and UDP headers
# /VMC/Ext/OK calibration state: 0 uncalibrated, 1 waiting, 2 calibrating, 3 calibrated.
CALIBRATION_STATE_NONE, CALIBRATION_STATE_RUNNING, CALIBRATION_STATE_DONE = 0, 2, 3
BONES: tuple[tuple[int, str], ...] = tuple(
    (j, name) for j, name in enumerate(HUMANOID_BONES) if name is not None)


def osc_message(address: str, *args) -> OscMessage:
    """An OSC message with explicit types: str 's', int 'i', float 'f' (float32)."""
    b = OscMessageBuilder(address=address)
    for a in args:
        kind = "s" if isinstance(a, str) else "i" if isinstance(a, (int, np.integer)) else "f"
        b.add_arg(a if kind == "s" else int(a) if kind == "i" else float(a), arg_type=kind)
    return b.build()


class OSCTemplate:
    """A message whose trailing numbers change every frame. python-osc builds it once with
    placeholders; each frame repacks only the numbers (python-osc's build parses its own
    output back, ~60 us a message). Byte-equal to building it anew (tested)."""

    def __init__(self, address: str, *fixed, floats: int = 0, ints: int = 0):
        dgram = osc_message(address, *fixed, *[0] * ints, *[0.0] * floats).dgram
        self.prefix = dgram[:len(dgram) - 4 * (floats + ints)]
        self.pack = struct.Struct(">" + "i" * ints + "f" * floats).pack

    def __call__(self, *values) -> bytes:
        return self.prefix + self.pack(*values)


_BUNDLE_HEAD = OscBundleBuilder(IMMEDIATELY).build().dgram   # "#bundle\0" + time tag
_SIZE = struct.Struct(">i").pack


def pack_bundles(messages: Iterable[bytes], max_bytes: int = MAX_DATAGRAM) -> list[bytes]:
    """Greedily fill OSC bundles with message datagrams, in order, each bundle at most
    ``max_bytes`` (an element is its 4-byte size and the message)."""
    out, group, size = [], [], len(_BUNDLE_HEAD)
    for m in messages:
        need = 4 + len(m)
        if len(_BUNDLE_HEAD) + need > max_bytes:
            raise ValueError(f"an OSC message of {len(m)} bytes cannot fit a bundle")
        if size + need > max_bytes:
            out.append(b"".join(group))
            group, size = [], len(_BUNDLE_HEAD)
        if not group:
            group.append(_BUNDLE_HEAD)
        group += (_SIZE(len(m)), m)
        size += need
    if group:
        out.append(b"".join(group))
    return out


_ROOT = OSCTemplate("/VMC/Ext/Root/Pos", "root", floats=7)
_BONE = {name: OSCTemplate("/VMC/Ext/Bone/Pos", name, floats=7) for _, name in BONES}
_OK = OSCTemplate("/VMC/Ext/OK", ints=4)
_TIME = OSCTemplate("/VMC/Ext/T", floats=1)


def check_bone_positions(v):
    if v not in BONE_POSITIONS:
        raise ValueError(f"expected {' or '.join(BONE_POSITIONS)} (performer: every bone at "
                         f"the performer's rest offset; hips: only Hips), got {v!r}")
    return v


def vmc_messages(pose: PerformerPose, rest_offsets, t: float,
                 bone_positions: str = "performer") -> list[bytes]:
    """The message datagrams of one frame; ``rest_offsets`` (24, 3) model frame (this
    performer's), ``t`` the sender's clock in seconds, ``bone_positions`` what the bones'
    position fields carry (module docstring)."""
    if not math.isfinite(t):
        raise ValueError("t is not finite")
    check_bone_positions(bone_positions)
    off = convert_positions(rest_offsets, (NUM_JOINTS, 3), "unity", "rest_offsets")
    if np.shape(pose.local_quats) != (NUM_JOINTS, 4):
        raise ValueError("local_quats must be (24, 4)")
    xyzw = convert_quats(pose.local_quats, "unity", "local_quats")[:, [1, 2, 3, 0]]
    root = np.zeros(3)
    if pose.root_position is not None:
        pelvis = convert_positions(pose.root_position, (3,), "unity", "root_position")
        root = pelvis - off[0] + 0.0  # Hips' local position is its rest offset
    msgs = [_ROOT(*root.tolist(), 0.0, 0.0, 0.0, 1.0)]
    if bone_positions == "hips":   # Hips (SMPL joint 0) keeps its offset; the rest a placeholder
        off = np.concatenate((off[:1], np.zeros_like(off[1:])))
    rows = np.concatenate((off, xyzw), axis=1).tolist()
    msgs += [_BONE[name](*rows[j]) for j, name in BONES]
    if pose.flags & CALIBRATING:
        state = CALIBRATION_STATE_RUNNING
    elif pose.flags & NOT_CALIBRATED:
        state = CALIBRATION_STATE_NONE
    else:
        state = CALIBRATION_STATE_DONE
    msgs.append(_OK(1, state, 0, 0 if pose.flags & DEGRADED else 1))
    msgs.append(_TIME(float(t)))
    return msgs


def encode_vmc(pose: PerformerPose, rest_offsets, t: float,
               max_bytes: int = MAX_DATAGRAM, bone_positions: str = "performer") -> list[bytes]:
    """One frame as VMC bundles (two for a full body), each at most ``max_bytes``."""
    return pack_bundles(vmc_messages(pose, rest_offsets, t, bone_positions), max_bytes)


class RateCap:
    """At most ``max_hz`` sends per second on average, on the caller's clock (seconds);
    None: no cap. A frame up to 10% of a period early still passes (jitter at a cap equal
    to the frame rate), the schedule keeps its phase, and a gap never causes a burst."""

    def __init__(self, max_hz: float | None = None):
        if max_hz is not None and not (math.isfinite(max_hz) and max_hz > 0):
            raise ValueError("max_hz must be a positive number or None")
        self.period = 0.0 if max_hz is None else 1.0 / max_hz
        self.next_t = -math.inf
        self.dropped = 0

    def ready(self, t: float) -> bool:
        if t < self.next_t - 0.1 * self.period:
            self.dropped += 1
            return False
        late = t - self.next_t
        self.next_t = self.next_t + self.period if late < self.period else t + self.period
        return True


# -- transport ---------------------------------------------------------------------------

class OSCUDPSender:
    """A thin asyncio UDP transport: datagrams out to one address, nothing interpreted.
    A closed port at the far end (ICMP refusals) is counted, never raised."""

    class _Protocol(asyncio.DatagramProtocol):
        def __init__(self):
            self.errors = 0

        def error_received(self, exc):
            self.errors += 1

    def __init__(self, transport, protocol, address: str = ""):
        self.transport, self.protocol, self.sent = transport, protocol, 0
        self.address = address

    @classmethod
    async def open(cls, host: str = VMC_HOST, port: int = VMC_PORT) -> "OSCUDPSender":
        loop = asyncio.get_running_loop()
        transport, protocol = await loop.create_datagram_endpoint(cls._Protocol,
                                                                  remote_addr=(host, port))
        return cls(transport, protocol, f"{host}:{port}")

    def send(self, datagrams: Iterable[bytes]) -> None:
        for d in datagrams:
            self.transport.sendto(d)
            self.sent += 1

    def close(self) -> None:
        self.transport.close()


class VMCOutput:
    """One performer to one VMC receiver, rate-capped."""

    def __init__(self, sender: OSCUDPSender, max_hz: float | None = 60.0, t0: float = 0.0,
                 bone_positions: str = "performer"):
        self.sender, self.cap, self.t0 = sender, RateCap(max_hz), t0
        self.bone_positions = check_bone_positions(bone_positions)

    @classmethod
    async def open(cls, host: str = VMC_HOST, port: int = VMC_PORT,
                   max_hz: float | None = 60.0, t0: float = 0.0,
                   bone_positions: str = "performer") -> "VMCOutput":
        """``t0``: the server clock's start; ``/VMC/Ext/T`` is the time since it."""
        return cls(await OSCUDPSender.open(host, port), max_hz, t0, bone_positions)

    def submit(self, pose: PerformerPose, info, t: float) -> bool:
        """Send this frame unless the rate cap says wait; True when sent. ``info``: the
        performer (``PerformerInfo``, its rest offsets), or the (24, 3) rest offsets."""
        if not self.cap.ready(t):
            return False
        offsets = getattr(info, "rest_offsets", info)
        self.sender.send(encode_vmc(pose, offsets, t - self.t0,
                                    bone_positions=self.bone_positions))
        return True

    def describe(self) -> str:
        return (f"udp -> {self.sender.address} (VMC: VSeeFace, Warudo, VNyan, ...; bone "
                f"positions: {self.bone_positions})")

    def close(self) -> None:
        self.sender.close()
