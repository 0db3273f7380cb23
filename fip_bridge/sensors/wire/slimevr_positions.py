"""SlimeVR sensor positions: the body-position byte of packet 15 (sensor info), numbered as
the tracker firmware numbers it, and the FIP sites six of them stand for.

Checked against (numbers and names are facts from there, nothing else is taken):

- SlimeVR-Tracker-ESP ``src/sensors/sensorposition.h``: ``enum class SensorPosition``,
  POSITION_NO 0, POSITION_HEAD 1, ... POSITION_RIGHT_SHOULDER 20, then the fingers 21-50
  (left thumb, index, middle, ring, little, each proximal, intermediate, distal; then right);
- SlimeVR-Server ``server/core/src/main/java/dev/slimevr/tracking/trackers/TrackerPosition.kt``:
  the server reads this byte with ``TrackerPosition.getById`` (``UDPPacket15SensorInfo`` in
  ``udp/UDPPacket.kt``), and its ids are the same numbers. It names 21-23 and 36-38 thumb
  metacarpal, proximal, distal where the firmware says proximal, intermediate, distal (the same
  three thumb bones); the names here are the firmware's.

SolarXR's ``BodyPart`` (1 head, 5 hip, ...) is a different numbering, the server's own; it is
not what the trackers send.
"""

from __future__ import annotations

# In firmware order from 0: index = the number on the wire.
_BODY = ("none", "head", "neck", "upper_chest", "chest", "waist", "hip",
         "left_upper_leg", "right_upper_leg", "left_lower_leg", "right_lower_leg",
         "left_foot", "right_foot", "left_lower_arm", "right_lower_arm",
         "left_upper_arm", "right_upper_arm", "left_hand", "right_hand",
         "left_shoulder", "right_shoulder")
_FINGERS = tuple(f"{side}_{finger}_{bone}" for side in ("left", "right")
                 for finger in ("thumb", "index", "middle", "ring", "little")
                 for bone in ("proximal", "intermediate", "distal"))
POSITIONS: dict[int, str] = dict(enumerate(_BODY + _FINGERS))   # 0 .. 50

# The positions FIP has a sensor site for; every other one is named but left unplaced.
FIP_SITES = {"head": "head", "hip": "pelvis",
             "left_lower_arm": "left_forearm", "right_lower_arm": "right_forearm",
             "left_lower_leg": "left_shank", "right_lower_leg": "right_shank"}


def position_name(code: int) -> str:
    """The firmware's name for a position byte; a number it does not define (newer firmware)
    is named by its number, so the log still says what was announced."""
    return POSITIONS.get(code, f"position_{code}")
