"""VRChat OSC trackers output: up to 8 trackers (and optionally the head) in world space.

VRChat listens on UDP 9000 for ``/tracking/trackers/N/position (x y z)`` and
``/tracking/trackers/N/rotation (x y z)``, N = 1..8: Unity's frame, metres, Euler angles in
degrees in Unity's order (Z first, then X, then Y about the fixed axes, so ``R = Ry @ Rx @ Rz``).
VRChat's OSC-trackers page names the body parts a full-body set covers: hip, chest, feet,
knees and elbows; the numbers carry no meaning to VRChat (its calibration matches trackers
to body parts by where they are), so the default numbering is SlimeVR-Server's: 1 hip,
2/3 left/right foot, 4/5 left/right knee, 6 chest, 7/8 left/right elbow.

Each tracker sits on a joint and turns with a bone, as a strapped-on tracker would:

| part | position | rotation (SlimeVR-Server's choice) |
|---|---|---|
| hip | pelvis | pelvis |
| chest | spine3 (upper chest) | spine3 |
| left/right_foot | ankle | the foot (ankle joint) |
| left/right_knee | knee | the thigh (hip joint) |
| left/right_elbow | elbow | the upper arm (shoulder joint) |

The set and its numbering are the ``trackers`` option (a list of part names, the i-th is
tracker i). ``/tracking/trackers/head/position`` (the SMPL head joint) and ``/rotation``
(its heading only: ``(0, yaw, 0)``) are sent every frame too unless ``head = false``:
VRChat's OSC-trackers page says the head addresses align the sender's tracking space with
VRChat's, the sent head matched to the headset, so the trackers follow the headset as the
user walks and turns even without root translation (and FIP's IMU heading drift is taken
out). Checked against docs.vrchat.com/docs/osc-trackers ("OSC Addresses", "Tracking Space")
and SlimeVR-Server ``server/core/src/main/java/dev/slimevr/osc/VRCOSCHandler.kt``: it sends
``head/position`` every frame and ``head/rotation`` as ``(0, yaw, 0)`` at each yaw reset
(``yawAlign``), and its own OSC-trackers receiver aligns as ``R_off (p - head) + headset``
with ``R_off`` the headset's yaw times the sent head rotation's inverse.

Pure encoder plus the shared thin UDP transport (:class:`fip_bridge.outputs.vmc.OSCUDPSender`).
"""

from __future__ import annotations

import numpy as np

from ..body.joints import JOINT_INDEX, NUM_JOINTS
from .pose import PerformerPose
from .protocol import convert_positions, convert_quats
from .vmc import MAX_DATAGRAM, OSCTemplate, OSCUDPSender, RateCap, pack_bundles

VRCHAT_HOST, VRCHAT_PORT = "127.0.0.1", 9000
MAX_TRACKERS = 8
PARTS: dict[str, tuple[str, str]] = {   # body part -> (position joint, rotation joint)
    "hip": ("pelvis", "pelvis"),
    "chest": ("spine3", "spine3"),
    "left_foot": ("L_ankle", "L_ankle"), "right_foot": ("R_ankle", "R_ankle"),
    "left_knee": ("L_knee", "L_hip"), "right_knee": ("R_knee", "R_hip"),
    "left_elbow": ("L_elbow", "L_shoulder"), "right_elbow": ("R_elbow", "R_shoulder"),
}
DEFAULT_TRACKERS = ("hip", "left_foot", "right_foot", "left_knee", "right_knee", "chest",
                    "left_elbow", "right_elbow")
HEAD_JOINT = "head"
# (VRChat tracker id, body part) of the default set
TRACKERS: tuple[tuple[str, str], ...] = tuple((str(i + 1), p) for i, p in enumerate(DEFAULT_TRACKERS))


def check_trackers(parts) -> tuple[str, ...]:
    """A list of body parts (or one string joined by '+', for the command line) -> a tuple;
    ValueError naming the known parts."""
    if isinstance(parts, str):
        parts = [p for p in parts.split("+") if p]
    if not isinstance(parts, (list, tuple)) or not 1 <= len(parts) <= MAX_TRACKERS:
        raise ValueError(f"expected 1-{MAX_TRACKERS} body parts, e.g. hip+left_foot+right_foot")
    bad = [p for p in parts if p not in PARTS]
    if bad or len(set(parts)) != len(parts):
        raise ValueError(f"{bad or 'a repeated part'}: parts are {', '.join(PARTS)} (each once)")
    return tuple(parts)


def unity_euler_degrees(m: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) in Unity's frame to Unity Euler angles (..., 3): (x, y, z)
    degrees with ``R = Ry(y) @ Rx(x) @ Rz(z)`` (``rotations.euler_to_matrix`` order "YXZ"
    of (y, x, z)). x in [-90, 90]; at x = +-90 (gimbal lock) z is 0."""
    m = np.asarray(m, dtype=np.float64)
    cx = np.hypot(m[..., 1, 0], m[..., 1, 1])    # cos x >= 0; atan2 stays exact near the poles
    x = np.arctan2(-m[..., 1, 2], cx)
    lock = cx < 1e-8  # ~sqrt(eps): where either branch is exact to ~1e-8
    y = np.where(lock, np.arctan2(-m[..., 2, 0], m[..., 0, 0]),
                 np.arctan2(m[..., 0, 2], m[..., 2, 2]))
    z = np.where(lock, 0.0, np.arctan2(m[..., 1, 0], m[..., 1, 1]))
    return np.degrees(np.stack((x, y, z), axis=-1)) + 0.0  # no -0.0


def quat_matrices(q: np.ndarray) -> np.ndarray:
    """Unit wxyz quaternions (..., 4) to matrices (..., 3, 3): ``rotations.quat_to_matrix``
    in numpy, since torch's per-call overhead dominates for 9 joints (tested equal)."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    return np.stack((
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ), axis=-1).reshape(np.shape(q)[:-1] + (3, 3))


def _unity_world(pose: PerformerPose, parts: tuple[str, ...], head: bool) -> tuple[list, list]:
    """World positions and Euler angles (Unity frame) of each tracker, in ``parts`` order then
    the head; the whole pose is checked."""
    pos = convert_positions(pose.world_positions, (NUM_JOINTS, 3), "unity", "world_positions")
    if np.shape(pose.global_quats) != (NUM_JOINTS, 4):
        raise ValueError("global_quats must be (24, 4)")
    pj = [JOINT_INDEX[PARTS[p][0]] for p in parts] + [JOINT_INDEX[HEAD_JOINT]] * head
    rj = [JOINT_INDEX[PARTS[p][1]] for p in parts] + [JOINT_INDEX[HEAD_JOINT]] * head
    q = convert_quats(pose.global_quats, "unity", "global_quats")[rj]
    euler = unity_euler_degrees(quat_matrices(q))
    if head:   # heading only: the alignment is a turn about Y (as SlimeVR-Server sends it)
        euler[-1, 0] = euler[-1, 2] = 0.0
    return pos[pj].tolist(), euler.tolist()


_TEMPLATES = {t: (OSCTemplate(f"/tracking/trackers/{t}/position", floats=3),
                 OSCTemplate(f"/tracking/trackers/{t}/rotation", floats=3))
              for t in [str(i + 1) for i in range(MAX_TRACKERS)] + ["head"]}


def vrchat_messages(pose: PerformerPose, head: bool = True,
                    parts: tuple[str, ...] = DEFAULT_TRACKERS) -> list[bytes]:
    """Message datagrams: position and rotation of tracker i = ``parts[i - 1]`` (and the head
    when ``head``)."""
    pos, euler = _unity_world(pose, parts, head)
    ids = [str(i + 1) for i in range(len(parts))] + ["head"] * head
    msgs = []
    for i, tracker in enumerate(ids):
        position, rotation = _TEMPLATES[tracker]
        msgs += (position(*pos[i]), rotation(*euler[i]))
    return msgs


def encode_vrchat(pose: PerformerPose, head: bool = True, bundle: bool = False,
                  max_bytes: int = MAX_DATAGRAM,
                  parts: tuple[str, ...] = DEFAULT_TRACKERS) -> list[bytes]:
    """One frame as datagrams: one message each (what VRChat documents), or bundles."""
    msgs = vrchat_messages(pose, head, parts)
    return pack_bundles(msgs, max_bytes) if bundle else msgs


class VRChatOutput:
    """One performer to VRChat, rate-capped."""

    def __init__(self, sender: OSCUDPSender, max_hz: float | None = 60.0, head: bool = True,
                 bundle: bool = False, parts: tuple[str, ...] = DEFAULT_TRACKERS):
        self.sender, self.cap, self.head, self.bundle = sender, RateCap(max_hz), head, bundle
        self.parts = check_trackers(parts)

    @classmethod
    async def open(cls, host: str = VRCHAT_HOST, port: int = VRCHAT_PORT,
                   max_hz: float | None = 60.0, head: bool = True,
                   bundle: bool = False, parts: tuple[str, ...] = DEFAULT_TRACKERS) -> "VRChatOutput":
        return cls(await OSCUDPSender.open(host, port), max_hz, head, bundle, parts)

    def submit(self, pose: PerformerPose, info=None, t: float = 0.0) -> bool:
        """Send this frame unless the rate cap says wait; True when sent (``info``, the
        performer, is not needed: trackers are world poses)."""
        if not self.cap.ready(t):
            return False
        self.sender.send(encode_vrchat(pose, self.head, self.bundle, parts=self.parts))
        return True

    def describe(self) -> str:
        head = ", head (space alignment)" if self.head else ""
        return (f"udp -> {self.sender.address} (VRChat OSC trackers: "
                f"{', '.join(f'{i + 1} {p}' for i, p in enumerate(self.parts))}{head})")

    def close(self) -> None:
        self.sender.close()
