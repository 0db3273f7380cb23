"""Acclaim ASF skeleton + AMC motion (the CMU mocap format).

ASF conventions (column vectors): a bone's ``axis a1 a2 a3 XYZ`` gives its frame
``C = R_Z(a3) @ R_Y(a2) @ R_X(a1)`` (the listed rotations are applied first to last), and
its ``dof`` values in an AMC frame give ``M`` the same way (first dof applied first). The
bone's world rotation relative to the zero pose is ``D_b = D_parent @ C_b M_b C_b^T``, and
it carries the bone vector ``direction * length`` (in ASF's global frame). So a source
joint sits at each bone's START, rotates with ``L_b = C_b M_b C_b^T`` (identity in the
zero pose) and its children are offset by its bone vector.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .bvh import UNIT_SCALES, choose_scale, euler_np, extent, read_source
from .source import MotionFormatError, SourceMotion

_ROOT_DOFS = {"TX", "TY", "TZ", "RX", "RY", "RZ"}
_BONE_DOFS = {"rx", "ry", "rz"}


@dataclass
class AsfBone:
    name: str
    direction: np.ndarray        # unit vector, ASF global frame
    length: float                # file units
    axis: np.ndarray             # the three axis angles as written
    axis_order: str              # e.g. "XYZ"
    dofs: list[str]              # e.g. ["rx", "rz"]
    line: int


@dataclass
class AsfSkeleton:
    path: str
    name: str
    joint_names: list[str]       # "root", then one joint per bone (at the bone's start)
    parents: list[int]
    offsets: np.ndarray          # (J, 3) metres
    axes: np.ndarray             # (J, 3, 3) each joint's C matrix (root: its orientation)
    dofs: list[list[str]]        # per joint; the root's is its `order` (TX .. RZ)
    end_sites: dict[int, np.ndarray]
    scale: float                 # metres per file length unit
    unit: object
    degrees: bool
    root_position: np.ndarray    # file units
    bones: dict[str, AsfBone] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)


def _axis_matrix(angles, order: str, degrees: bool) -> np.ndarray:
    # "XYZ" applies X first, so the matrix product reads Z @ Y @ X
    return euler_np(np.asarray(angles, float)[::-1], order[::-1].upper(), degrees=degrees)


def _floats(toks, n, path, line, what):
    if len(toks) != n:
        raise MotionFormatError(path, line, f"{what} needs {n} numbers, found {len(toks)}")
    try:
        vals = np.array([float(t) for t in toks])
    except ValueError as e:
        raise MotionFormatError(path, line, f"{what}: non-numeric value ({e})") from None
    if not np.isfinite(vals).all():
        raise MotionFormatError(path, line, f"{what}: NaN or infinite value")
    return vals


def load_asf(text_or_path, unit="auto", path: str | None = None) -> AsfSkeleton:
    """Parse an ASF skeleton. ``unit`` as in :func:`load_bvh`; "auto" reads ``:units length
    L`` as inch/L (CMU: 0.45) unless another unit makes the zero pose 1.4-2.1 m tall."""
    text, path = read_source(text_or_path, path)
    lines = [ln.split("#", 1)[0].strip() for ln in text.split("\n")]
    section, name, length_unit, degrees = None, "", 1.0, True
    root = {"order": ["TX", "TY", "TZ", "RX", "RY", "RZ"], "axis": "XYZ",
            "position": np.zeros(3), "orientation": np.zeros(3)}
    bones: dict[str, AsfBone] = {}
    children: dict[str, list[str]] = {}
    cur: dict | None = None
    in_hier = False
    for ln, s in enumerate(lines, 1):
        if not s:
            continue
        toks = s.split()
        if s.startswith(":"):
            if cur is not None or in_hier:
                raise MotionFormatError(path, ln, f"{toks[0]} inside a begin/end block")
            section = toks[0][1:].lower()
            if section == "name" and len(toks) > 1:
                name = " ".join(toks[1:])
            elif section == "units" and len(toks) > 1:  # ":units length 0.45" on one line
                toks = toks[1:]
            else:
                continue
        key = toks[0].lower()
        if section == "units":
            if key == "length":
                length_unit = float(_floats(toks[1:], 1, path, ln, "length")[0])
                if length_unit <= 0:
                    raise MotionFormatError(path, ln, "length unit must be positive")
            elif key == "angle":
                if len(toks) != 2 or toks[1].lower() not in ("deg", "rad"):
                    raise MotionFormatError(path, ln, "angle must be 'deg' or 'rad'")
                degrees = toks[1].lower() == "deg"
        elif section == "root":
            if key == "order":
                order = [t.upper() for t in toks[1:]]
                if set(order) - _ROOT_DOFS or len(set(order)) != len(order):
                    raise MotionFormatError(path, ln, f"bad root order {' '.join(toks[1:])}")
                root["order"] = order
            elif key == "axis":
                if len(toks) != 2 or set(toks[1].upper()) - set("XYZ") or len(toks[1]) != 3:
                    raise MotionFormatError(path, ln, "bad root axis")
                root["axis"] = toks[1].upper()
            elif key in ("position", "orientation"):
                root[key] = _floats(toks[1:], 3, path, ln, key)
        elif section == "bonedata":
            if key == "begin":
                if cur is not None:
                    raise MotionFormatError(path, ln, "'begin' before the previous 'end'")
                cur = {"line": ln, "dofs": [], "axis": np.zeros(3), "order": "XYZ"}
            elif cur is None:
                raise MotionFormatError(path, ln, f"{toks[0]!r} outside a begin/end block")
            elif key == "end":
                for k in ("name", "direction", "length"):
                    if k not in cur:
                        raise MotionFormatError(path, cur["line"], f"bone without {k}")
                if cur["name"] in bones or cur["name"] == "root":
                    raise MotionFormatError(path, cur["line"], f"duplicate bone {cur['name']}")
                d = cur["direction"]
                norm = np.linalg.norm(d)
                bones[cur["name"]] = AsfBone(cur["name"], d / norm if norm > 0 else d,
                                             cur["length"], cur["axis"], cur["order"],
                                             cur["dofs"], cur["line"])
                cur = None
            elif key == "name":
                cur["name"] = toks[1] if len(toks) > 1 else ""
            elif key == "direction":
                cur["direction"] = _floats(toks[1:], 3, path, ln, "direction")
            elif key == "length":
                cur["length"] = _floats(toks[1:], 1, path, ln, "length")[0]
            elif key == "axis":
                cur["axis"] = _floats(toks[1:4], 3, path, ln, "axis")
                order = toks[4].upper() if len(toks) == 5 else ""
                if len(order) != 3 or set(order) - set("XYZ"):
                    raise MotionFormatError(path, ln, "axis needs 3 angles and an order")
                cur["order"] = order
            elif key == "dof":
                dofs = [t.lower() for t in toks[1:]]
                bad = [t for t in dofs if t not in _BONE_DOFS]
                if bad:
                    raise MotionFormatError(path, ln, f"unsupported dof {bad[0]!r} "
                                                      "(only rx ry rz on bones)")
                cur["dofs"] = dofs
            # limits, bodymass, cofmass, id: not needed for kinematics
        elif section == "hierarchy":
            if key == "begin":
                in_hier = True
            elif key == "end":
                in_hier = False
            elif in_hier:
                for b in toks:
                    if b != "root" and b not in bones:
                        raise MotionFormatError(path, ln, f"unknown bone {b!r} in :hierarchy")
                children.setdefault(toks[0], []).extend(toks[1:])
    if cur is not None:
        raise MotionFormatError(path, len(lines), "bone 'begin' without 'end'")
    if in_hier:
        raise MotionFormatError(path, len(lines), ":hierarchy 'begin' without 'end'")

    # joints in depth-first order, parents first
    joint_names, parents, bone_of = ["root"], [-1], [None]
    stack = [(c, 0) for c in reversed(children.get("root", []))]
    while stack:
        b, par = stack.pop()
        if b in joint_names:
            raise MotionFormatError(path, bones[b].line, f"bone {b!r} has two parents")
        joint_names.append(b)
        parents.append(par)
        bone_of.append(bones[b])
        j = len(joint_names) - 1
        stack.extend((c, j) for c in reversed(children.get(b, [])))
    missing = [b for b in bones if b not in joint_names]
    if missing:
        raise MotionFormatError(path, bones[missing[0]].line,
                                f"bone {missing[0]!r} is not reachable from root")

    vec = [np.zeros(3) if b is None else b.direction * b.length for b in bone_of]
    offsets = np.array([root["position"]] + [vec[p] for p in parents[1:]], dtype=float)
    has_child = set(parents[1:])
    end_sites = {j: vec[j] for j in range(1, len(joint_names)) if j not in has_child}
    axes = np.stack([_axis_matrix(root["orientation"], root["axis"], degrees)] +
                    [_axis_matrix(b.axis, b.axis_order, degrees) for b in bone_of[1:]])
    pos = [offsets[0]]  # zero pose: sum the bone vectors
    for j in range(1, len(parents)):
        pos.append(pos[parents[j]] + offsets[j])
    pts = np.concatenate([np.array(pos), [pos[j] + v for j, v in end_sites.items()]])
    bases = {k: v / length_unit for k, v in UNIT_SCALES.items() if k != "cmu"}
    bases = {"inch": bases.pop("inch"), **bases}  # the Acclaim reading first
    label, scale = choose_scale(unit, [extent(pts)], bases)
    return AsfSkeleton(
        path=path, name=name, joint_names=joint_names, parents=parents,
        offsets=offsets * scale, axes=axes,
        dofs=[root["order"]] + [b.dofs for b in bone_of[1:]],
        end_sites={j: v * scale for j, v in end_sites.items()}, scale=scale,
        unit=label if not isinstance(label, str) or length_unit == 1 else
        f"{label}/{length_unit:g}", degrees=degrees, root_position=root["position"],
        bones=bones, meta={"length_unit": float(length_unit), "extent_m": extent(pts) * scale})


def load_amc(text_or_path, skeleton, fps: float = 120, name: str | None = None,
             path: str | None = None) -> SourceMotion:
    """Read AMC frames for ``skeleton`` (an :class:`AsfSkeleton` or anything load_asf reads)."""
    if not isinstance(skeleton, AsfSkeleton):
        skeleton = load_asf(skeleton)
    text, path = read_source(text_or_path, path)
    sk = skeleton
    cols, col = {}, 0  # bone name -> (first column, count)
    for jn, d in zip(sk.joint_names, sk.dofs):
        if d:
            cols[jn] = (col, len(d))
            col += len(d)
    ncol, nbones = col, len(cols)
    degrees = sk.degrees
    rows: list[list[float]] = []
    row: list | None = None
    starts: list[int] = []  # line of each frame number, to place errors found later
    seen: set[str] = set()
    last = 0  # the last non-blank line

    def close_frame(ln):  # ln: where the missing lines were due
        if row is not None and len(seen) != nbones:
            miss = sorted(set(cols) - seen)
            raise MotionFormatError(path, ln, f"frame {len(rows)} lacks {', '.join(miss[:4])}"
                                              " (truncated file?)")

    for ln, raw in enumerate(text.split("\n"), 1):
        s = raw.strip()
        if not s or s[0] == "#":
            continue
        if s[0] == ":":
            if rows:
                raise MotionFormatError(path, ln, f"header {s!r} inside the frames")
            degrees = {":DEGREES": True, ":RADIANS": False}.get(s.upper(), degrees)
            continue
        toks = s.split()
        last = ln
        if len(toks) == 1 and toks[0].isdigit():
            close_frame(ln)
            row = [0.0] * ncol
            rows.append(row)
            starts.append(ln)
            seen = set()
            continue
        if row is None:
            raise MotionFormatError(path, ln, f"{toks[0]!r} before the first frame number")
        bone = toks[0]
        if bone not in cols:
            what = "has no dof" if bone in sk.bones else "unknown bone"
            raise MotionFormatError(path, ln, f"{what} {bone!r}")
        if bone in seen:
            raise MotionFormatError(path, ln, f"{bone!r} twice in frame {len(rows)}")
        c0, n = cols[bone]
        if len(toks) - 1 != n:
            raise MotionFormatError(path, ln, f"{bone}: expected {n} values, "
                                              f"found {len(toks) - 1}")
        try:
            vals = [float(t) for t in toks[1:]]
        except ValueError:
            bad = next(t for t in toks[1:] if not _is_float(t))
            raise MotionFormatError(path, ln, f"non-numeric value {bad[:30]!r}") from None
        row[c0:c0 + n] = vals
        seen.add(bone)
    close_frame(last + 1)
    if not rows:
        raise MotionFormatError(path, None, "no frames")

    vals = np.array(rows, dtype=np.float64).reshape(len(rows), ncol)
    bad = ~np.isfinite(vals)
    if bad.any():
        t, c = np.argwhere(bad)[0]
        bone = next(b for b, (c0, n) in cols.items() if c0 <= c < c0 + n)
        lines = text.split("\n")
        ln = next(k for k in range(starts[t], len(lines) + 1)
                  if lines[k - 1].split()[:1] == [bone])
        raise MotionFormatError(path, ln, f"{bone}: NaN or infinite value")
    T, J = len(rows), len(sk.joint_names)
    rot = np.broadcast_to(np.eye(3), (T, J, 3, 3)).copy()
    trans = np.broadcast_to(sk.offsets, (T, J, 3)).copy()
    for j, (jn, dofs) in enumerate(zip(sk.joint_names, sk.dofs)):
        if jn not in cols:
            continue
        c0, _ = cols[jn]
        rdofs = [(i, d[-1].upper()) for i, d in enumerate(dofs) if d[0].lower() == "r"]
        if rdofs:
            idx = [c0 + i for i, _ in rdofs][::-1]  # first listed is applied first
            order = "".join(a for _, a in rdofs)[::-1]
            m = euler_np(vals[:, idx], order, degrees=degrees)
            C = sk.axes[j]
            rot[:, j] = C @ m @ C.T
        if j == 0:
            tdofs = [(c0 + i, "XYZ".index(d[-1].upper())) for i, d in enumerate(dofs)
                     if d[0].upper() == "T"]
            for c, a in tdofs:  # AMC translation is added to the ASF root position
                trans[:, 0, a] = (sk.root_position[a] + vals[:, c]) * sk.scale
    fps = float(fps)
    return SourceMotion(
        name=name or (Path(path).stem if not path.startswith("<") else "motion"),
        path=path, joint_names=list(sk.joint_names), parents=list(sk.parents),
        offsets=sk.offsets.copy(), local_rot=rot.astype(np.float32),
        local_trans=trans.astype(np.float32), fps=fps,
        end_sites={j: v.copy() for j, v in sk.end_sites.items()},
        meta={"format": "asf/amc", "unit": sk.unit, "scale_to_m": sk.scale,
              "skeleton": sk.path, "source_fps": fps},
    )


def _is_float(tok: str) -> bool:
    try:
        float(tok)
        return True
    except ValueError:
        return False
