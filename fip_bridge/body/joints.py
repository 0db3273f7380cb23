"""The SMPL 24-joint tree and the joint sets Fast Inertial Poser uses.

Every other module takes joint indices, names and sensor sites from here, so the tables
exist exactly once. Indices and sets follow the FIP paper and its reference code
(see ``shared/docs/fip-reference.md``).
"""

from __future__ import annotations

JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "L_hip", "R_hip", "spine1", "L_knee", "R_knee", "spine2", "L_ankle",
    "R_ankle", "spine3", "L_foot", "R_foot", "neck", "L_collar", "R_collar", "head",
    "L_shoulder", "R_shoulder", "L_elbow", "R_elbow", "L_wrist", "R_wrist", "L_hand",
    "R_hand",
)
PARENTS: tuple[int, ...] = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21,
)
NUM_JOINTS = 24
JOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(JOINT_NAMES)}
# Each joint's left-right twin (itself on the midline): mirroring a motion swaps them.
MIRROR_JOINTS: tuple[int, ...] = tuple(
    JOINT_INDEX[{"L": "R", "R": "L"}[n[0]] + n[1:]] if n[:2] in ("L_", "R_") else i
    for i, n in enumerate(JOINT_NAMES))

# The 15 rotations the network regresses; the others come from the pelvis sensor (0) or
# are identity in the local frame (ankles' children, wrists, hands).
REGRESSED_JOINTS: tuple[int, ...] = (1, 2, 3, 4, 5, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19)
IGNORED_JOINTS: tuple[int, ...] = (7, 8, 10, 11, 20, 21, 22, 23)


def _world_source() -> tuple[int, ...]:
    """Per joint, the index into ``REGRESSED_JOINTS`` of the root-frame rotation its world
    rotation is (an ignored joint turns with its parent); -1 for the root (its world rotation
    is the pelvis sensor's)."""
    reg = {j: i for i, j in enumerate(REGRESSED_JOINTS)}
    src = [-1] * NUM_JOINTS
    for j in range(1, NUM_JOINTS):
        src[j] = src[PARENTS[j]] if j in IGNORED_JOINTS else reg[j]
    assert all(s >= 0 for s in src[1:]), "every joint but the root hangs from an estimated one"
    return tuple(src)


WORLD_SOURCE: tuple[int, ...] = _world_source()
# The 19 joints whose positions are supervised; also the rows of the 19x3 T-pose skeleton.
POSITION_JOINTS: tuple[int, ...] = (
    1, 2, 3, 4, 5, 6, 7, 8, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21,
)
# Leaves carry a sensor: L_wrist, R_wrist, L_ankle, R_ankle, head (the IMU order, less pelvis).
LEAF_JOINTS: tuple[int, ...] = (20, 21, 7, 8, 15)
UPPER_POSITION_JOINTS: tuple[int, ...] = (3, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21)
LOWER_POSITION_JOINTS: tuple[int, ...] = (1, 2, 4, 5, 7, 8)
# SIP: the global angle error of the hips and shoulders.
SIP_JOINTS: tuple[int, ...] = (1, 2, 16, 17)

# The six IMU sites in FIP's order. ``segment`` is the joint whose global rotation is the
# sensor's orientation; ``distal`` the joint the sensor sits near; ``fraction`` how far along
# segment -> distal the sensor is mounted (near the wrist / ankle, as the peers' vertices),
# ``surface`` an outward offset in the segment's T-pose frame (metres), so the sensor is on
# the skin, not the bone.
SENSOR_SITES: tuple[str, ...] = (
    "left_forearm", "right_forearm", "left_shank", "right_shank", "head", "pelvis",
)
SENSOR_SEGMENT: tuple[int, ...] = (18, 19, 4, 5, 15, 0)
SENSOR_DISTAL: tuple[int, ...] = (20, 21, 7, 8, 15, 0)
SENSOR_FRACTION: tuple[float, ...] = (0.85, 0.85, 0.85, 0.85, 0.0, 0.0)
SENSOR_SURFACE: tuple[tuple[float, float, float], ...] = (
    (0.0, 0.03, 0.0),    # back of the left forearm
    (0.0, 0.03, 0.0),    # back of the right forearm
    (0.0, 0.0, 0.05),    # front of the left shin
    (0.0, 0.0, 0.05),    # front of the right shin
    (0.0, 0.10, 0.06),   # forehead, above the head joint
    (0.0, 0.0, -0.10),   # lower back, behind the pelvis joint
)
ROOT_SENSOR = 5  # pelvis is the last sensor
NUM_SENSORS = 6
SENSOR_INDEX: dict[str, int] = {name: i for i, name in enumerate(SENSOR_SITES)}


def children(parent: int) -> list[int]:
    """Direct children of a joint."""
    return [j for j, p in enumerate(PARENTS) if p == parent]


def subtree(top: int) -> tuple[int, ...]:
    """``top`` and every joint below it, in index order."""
    out = [top]
    for j in out:
        out.extend(children(j))
    return tuple(sorted(out))


# Spine1 and all that hangs from it (spine, neck, head, collars, arms, hands): the upper
# body that upper/lower-body mixing takes from another clip (``train/windows.py``).
UPPER_BODY_JOINTS: tuple[int, ...] = subtree(3)   # 3, 6, 9, 12 .. 23


def skeleton_parent(j: int) -> int:
    """The joint a row of the 19x3 skeleton is measured from.

    FIP's skeleton h0 stores, for each position joint, its T-pose offset from its parent,
    except hips and spine1 (1, 2, 3), which are measured from the root.
    """
    return 0 if j in (1, 2, 3) else PARENTS[j]

# Unity ``HumanBodyBones`` name of each SMPL joint (VMC, VRChat and the Unity package use
# these); the hand ends have no Humanoid bone of their own.
HUMANOID_BONES: tuple[str | None, ...] = (
    "Hips", "LeftUpperLeg", "RightUpperLeg", "Spine", "LeftLowerLeg", "RightLowerLeg",
    "Chest", "LeftFoot", "RightFoot", "UpperChest", "LeftToes", "RightToes", "Neck",
    "LeftShoulder", "RightShoulder", "Head", "LeftUpperArm", "RightUpperArm",
    "LeftLowerArm", "RightLowerArm", "LeftHand", "RightHand", None, None,
)
