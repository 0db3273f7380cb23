"""A joint map for a rig that no built-in map knows, read off its joint names and its tree.

Mocap rigs name the same bones in a handful of ways (``LeftUpLeg``, ``lThigh``,
``UpperLeg_L``, ``thigh.L``, ``Bip01 L Thigh``, ``mixamorig:LeftUpLeg``, ``lfemur``), so a
name is split into a side and a part word, and each SMPL joint takes the first part word of
its list that the rig has on that side. Where names do not decide, the tree does: the elbow
is the wrist's parent, the shoulder the elbow's, the knee the ankle's, the hip the knee's;
the spine joints are spread over the chain from the pelvis to the neck. Twist, roll, end
and helper joints never carry an SMPL joint.

The rest pose is ``"auto"`` (``retarget._auto_reference``): the rig's zero pose if it stands
upright, else the clip's most upright frame, with the heading removed and the up axis found
from the body (Y-up or Z-up files alike). ``fip-bridge motion check --source F`` reports how
faithfully such a clip retargets; ``--write-map`` saves the guessed map to edit by hand.
"""

from __future__ import annotations

import re

import numpy as np

from .source import SourceMotion

_LEFT, _RIGHT = {"l", "left", "lft", "lt"}, {"r", "right", "rgt", "rt"}
_NOISE = {"twist", "roll", "end", "nub", "site", "top", "tip", "ik", "pole", "target", "helper",
          "null", "dummy", "prop", "weapon", "ctrl", "mch", "fk", "aux", "share", "corrective"}
_PREFIXES = ("def", "org", "bip01", "bip001", "bip", "b", "j", "jnt", "bone", "mixamorig",
             "character1", "cc", "base")
# SMPL joint (side-free) -> part words, best first
PARTS = {
    "pelvis": ("pelvis", "hips", "hip", "root"),
    "hip": ("upleg", "upperleg", "thigh", "femur", "hip"),
    "knee": ("leg", "lowerleg", "shin", "calf", "knee", "tibia", "lowleg", "loleg"),
    "ankle": ("ankle", "foot"),
    "foot": ("toebase", "toe", "toes", "ball", "foot"),
    "collar": ("clavicle", "collar", "collarbone", "shoulder"),
    "shoulder": ("upperarm", "arm", "shldr", "humerus", "uparm", "shoulder"),
    "elbow": ("forearm", "lowerarm", "elbow", "radius", "loarm", "lowarm"),
    "wrist": ("wrist", "hand"),
    "hand": ("handmiddle", "middle", "mid", "hand"),
    "spine": ("spine", "abdomen", "chest", "upperchest", "torso", "back", "lowerback",
              "upperback", "thorax", "waist"),
    "neck": ("neck", "lowerneck", "upperneck"),
    "head": ("head", "face"),
}
_WORDS = {w for ws in PARTS.values() for w in ws}


def split_name(name: str) -> tuple[str | None, str | None]:
    """(side "L"/"R"/None, part word) of a joint name; part None for twist/helper joints."""
    name = name.split(":")[-1].split("|")[-1]         # namespaces: "mixamorig:LeftArm"
    name = re.sub(r"([a-z])([A-Z])", r"\1 \2", name)   # camelCase: "lThigh", "LeftUpLeg"
    name = re.sub(r"([A-Z]+)([A-Z][a-z])", r"\1 \2", name)  # "LHipJoint" -> "L HipJoint"
    toks = [t for t in re.split(r"[^A-Za-z0-9]+", name.lower()) if t]
    while len(toks) > 1 and (toks[0] in _PREFIXES or toks[0].isdigit()):
        toks = toks[1:]
    side = None
    rest = []
    for t in toks:
        if t in _LEFT or t in _RIGHT:
            side = side or ("L" if t in _LEFT else "R")
        else:
            rest.append(t)
    word = re.sub(r"\d+", "", "".join(rest))
    if side is None:   # glued prefixes: "leftupleg", "lfemur", "rshin"
        for pre, s in (("left", "L"), ("right", "R"), ("l", "L"), ("r", "R")):
            if word.startswith(pre) and word[len(pre):] in _WORDS:
                side, word = s, word[len(pre):]
                break
    if _NOISE.intersection(toks):
        return side, None
    return side, word or None


class _Tree:
    def __init__(self, src: SourceMotion):
        self.names, self.parents = src.joint_names, src.parents
        self.parts = [split_name(n) for n in self.names]
        self.ends = set(src.end_sites)
        self.offsets = src.offsets
        self.rest = np.zeros_like(src.offsets)   # zero-pose positions (offsets summed)
        for j, p in enumerate(self.parents):
            self.rest[j] = (self.rest[p] if p >= 0 else 0.0) + src.offsets[j]

    def find(self, part: str, side: str | None, under: int | None = None) -> int | None:
        """The first joint, by the order of ``PARTS[part]``, then the tree's, on ``side``
        (and below ``under``)."""
        for word in PARTS[part]:
            for j, (s, w) in enumerate(self.parts):
                below = under is None or (j != under and self.descends(j, under))
                if w == word and s == side and below:
                    return j
        return None

    def descends(self, j: int, a: int) -> bool:
        while j >= 0:
            if j == a:
                return True
            j = self.parents[j]
        return False

    def below(self, named: int | None, child: int | None) -> int | None:
        """The joint above ``child``: ``named`` if it is an ancestor, else the tree's parent."""
        if child is None:
            return named
        if named is not None and named != child and self.descends(child, named):
            return named
        return self.up(child)

    def up(self, j: int) -> int:
        """The nearest ancestor that is not a twist/helper joint."""
        p = self.parents[j]
        while p >= 0 and self.parts[p][1] is None:
            p = self.parents[p]
        return p

    def path(self, a: int, b: int) -> list[int]:
        """Joints strictly between ancestor ``a`` and ``b``, top down, helpers left out."""
        out, j = [], self.parents[b]
        while j >= 0 and j != a:
            if self.parts[j][1] is not None:
                out.append(j)
            j = self.parents[j]
        return out[::-1]


def guess_map(src: SourceMotion) -> dict:
    """A joint map (``JointMap.load``'s JSON) for ``src``; KeyError naming what is missing."""
    t = _Tree(src)
    nm = lambda x: t.names[x]
    j: dict = {}
    limbs: dict = {}
    missing = []
    for side in ("L", "R"):
        ankle = t.find("ankle", side)
        knee = t.below(t.find("knee", side), ankle)
        hip = t.below(t.find("hip", side), knee)
        elbow, wrist = t.find("elbow", side), t.find("wrist", side)
        elbow = t.below(elbow, wrist)
        if wrist is None and elbow is not None and elbow in t.ends:
            wrist = elbow   # a forearm that ends in an End Site (ReActIdle): the wrist is there
            j[f"{side}_wrist"] = f"{nm(elbow)}/end"
        shoulder = t.up(elbow) if elbow is not None else None
        limbs[side] = dict(ankle=ankle, knee=knee, hip=hip, wrist=wrist, elbow=elbow,
                           shoulder=shoulder)
        missing += [f"{side}_{n}" for n, v in limbs[side].items() if v is None or v < 0]
    pelvis, head = t.find("pelvis", None), t.find("head", None)
    missing += [n for n, v in (("pelvis", pelvis), ("head", head)) if v is None]
    if missing:
        raise KeyError(f"{src.path}: cannot tell which of its joints are the SMPL "
                       f"{', '.join(missing)} ({', '.join(t.names[:10])}, ...); pass "
                       "--joint-map FILE (examples: fip_bridge/motion/maps/*.json)")
    neck = t.find("neck", None)
    if neck is not None and not t.descends(head, neck):
        neck = None
    top = neck if neck is not None else head
    hips = [limbs[s]["hip"] for s in "LR"]
    while pelvis >= 0 and not all(t.descends(x, pelvis) for x in (top, *hips)):
        pelvis = t.parents[pelvis]   # legs and spine part below the named pelvis (CC rigs)
    if pelvis < 0:
        raise KeyError(f"{src.path}: its legs and spine do not meet in one joint; pass "
                       "--joint-map FILE")
    chain = [x for x in t.path(pelvis, top) if t.parts[x][0] is None]
    j.update(pelvis=nm(pelvis), head=nm(head), **_spine(list(chain), pelvis, top, t))
    j["neck"] = nm(neck) if neck is not None else {
        "between": [nm(chain[-1] if chain else pelvis), nm(head)], "t": 0.5}
    for side, limb in limbs.items():
        for n in ("ankle", "knee", "hip", "elbow", "shoulder"):
            j[f"{side}_{n}"] = nm(limb[n])
        j.setdefault(f"{side}_wrist", nm(limb["wrist"]))
        toe = t.find("foot", side, under=limb["ankle"])
        j[f"{side}_foot"] = nm(toe) if toe is not None else (
            f"{nm(limb['ankle'])}/end" if limb["ankle"] in t.ends else None)
        hand = t.find("hand", side, under=limb["wrist"])
        j[f"{side}_hand"] = nm(hand) if hand not in (None, limb["wrist"]) else None
        # the collar: a clavicle joint of its own, unless it sits on the neck (ASF: the
        # spine's top would then have three children at one point, so no fitted turn)
        clav, sh = t.up(limb["shoulder"]), limb["shoulder"]
        own = t.parts[clav][0] == side and np.linalg.norm(t.rest[clav] - t.rest[top]) > 0.02
        j[f"{side}_collar"] = nm(clav) if own else {"between": [nm(clav), nm(sh)],
                                                   "t": 0.4 if t.parts[clav][0] == side else 0.5}
    return {"name": "auto", "description": f"guessed from the joint names of {src.path}",
            "rest": "auto", "joints": j}


def _spine(chain: list[int], pelvis: int, top: int, t: "_Tree") -> dict:
    """SMPL spine1-3 over the source's spine joints between the pelvis and the neck. A spine
    joint that sits on its parent (a zero offset: ASF's lowerback, Blender's first spine
    bone) carries no position of its own, but its rotation is the lower spine's."""
    nm = lambda x: t.names[x]
    low = pelvis
    while chain and float(np.linalg.norm(t.offsets[chain[0]])) < 0.01:
        low = chain.pop(0)
    n = len(chain)
    if n >= 3:
        return {"spine1": nm(chain[0]), "spine2": nm(chain[n // 2]), "spine3": nm(chain[-1])}
    if n == 2:
        a, b = nm(chain[0]), nm(chain[1])
        return {"spine1": a, "spine2": {"between": [a, b], "t": 0.5}, "spine3": b}
    if n == 1:   # as the built-in ReActIdle map: spread along the one spine bone
        lo, hi = nm(low), nm(chain[0])
        return {"spine1": {"between": [lo, hi], "t": 0.45},
                "spine2": {"between": [lo, hi], "t": 0.8}, "spine3": hi}
    lo, hi = nm(low), nm(top)   # no spine joint: SMPL's proportions along pelvis -> neck
    return {f"spine{k}": {"between": [lo, hi], "t": f}
            for k, f in ((1, 0.16), (2, 0.29), (3, 0.66))}
