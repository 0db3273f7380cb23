"""``fip-bridge motion check``: how faithfully each corpus retargets onto SMPL-24.

For every clip, forward kinematics of the retargeted rotations on the subject's own
skeleton (the source's bone lengths) is compared with the source's joint positions and
bone directions; the report gives mean and max per corpus, and the subjects' measurements.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from pathlib import Path

import numpy as np

from ..body.shapes import measurements_from_joints
from ..motion.files import load_motions
from ..motion.retarget import JointMap, retarget


def check_sources(sources, joint_map: str | None = None, limit: int | None = None,
                  write_map: str | None = None) -> dict:
    """Fidelity per corpus; ``write_map``: save the joint map the first clip used (a rig's
    guessed one, ``motion.automap``, to check and edit by hand) as JSON."""
    jmap = JointMap.load(joint_map) if joint_map else None
    per: dict[str, dict] = {}
    skipped: list[str] = []
    t0 = time.time()
    for src in load_motions([str(s) for s in sources],
                            on_error=lambda p, e: skipped.append(str(e))):
        corpus = src.meta.get("corpus", "custom")
        if limit and per.get(corpus, {}).get("clips", 0) >= limit:
            continue
        try:
            used = jmap or JointMap.for_source(src)
            clip, fid = retarget(src, used)
        except (KeyError, ValueError) as e:   # no map fits, or a map that names absent joints
            skipped.append(str(e).strip("'\""))
            continue
        c = per.setdefault(corpus, {"clips": 0, "frames": 0, "pos": [], "pos_max": 0.0,
                                    "dir": [], "dir_max": 0.0, "subjects": {}})
        if write_map and not Path(write_map).exists():
            Path(write_map).write_text(json.dumps(
                {"name": used.name, "description": used.description, "rest": used.rest,
                 "joints": used.joints}, indent=1))
        c.setdefault("maps", set()).add(used.name)
        c.setdefault("fallback", Counter()).update(clip.meta.get("canonical_fallback", ()))
        n = clip.local_rot.shape[0]
        c["clips"] += 1
        c["frames"] += n
        c["pos"].append((fid["pos_mean_m"], n))
        c["dir"].append((fid["dir_mean_deg"], n))
        c["pos_max"] = max(c["pos_max"], fid["pos_max_m"])
        c["dir_max"] = max(c["dir_max"], fid["dir_max_deg"])
        subj = str(src.meta.get("subject"))
        if subj not in c["subjects"]:
            m = measurements_from_joints(clip.rest_joints.double(), 0.0)
            c["subjects"][subj] = [round(float(x), 3) for x in m[1:]]
    report = {"seconds": round(time.time() - t0, 1), "skipped": skipped, "corpora": {}}
    lines = []
    for corpus, c in sorted(per.items()):
        w = lambda xs: float(np.average([x for x, _ in xs], weights=[n for _, n in xs]))
        r = {"clips": c["clips"], "frames": c["frames"], "pos_mean_mm": w(c["pos"]) * 1000,
             "pos_max_mm": c["pos_max"] * 1000, "dir_mean_deg": w(c["dir"]),
             "dir_max_deg": c["dir_max"], "joint_maps": sorted(c.get("maps", ())),
             "subject_height_arm_leg_m": c["subjects"],
             "canonical_fallback_clips": dict(sorted(c["fallback"].items()))}
        report["corpora"][corpus] = r
        lines.append(f"{corpus:11s} {r['clips']:5d} clips {r['frames']:8d} frames  position "
                     f"mean {r['pos_mean_mm']:.4f} mm max {r['pos_max_mm']:.4f} mm  bone direction "
                     f"mean {r['dir_mean_deg']:.4f} deg max {r['dir_max_deg']:.4f} deg  joint "
                     f"map {', '.join(r['joint_maps']) or '-'}")
        if r["canonical_fallback_clips"]:   # motion.canonical's rules that lacked the body
            lines.append("  canonical frame from the parent's (too little upright or bent-limb "
                         "motion, or a point the rig lacks), clips per joint: " + ", ".join(
                             f"{j} {n}" for j, n in r["canonical_fallback_clips"].items()))
    if skipped:
        lines.append(f"skipped {len(skipped)}: " + "; ".join(skipped))
    report["text"] = "\n".join(lines)
    return report
