"""BVH importer: any channel layout, any unit, vectorised MOTION parsing.

Position channels (on the root or any joint) replace that component of the joint's OFFSET,
as Blender and most exporters read them. Rotation channels form one Euler rotation per
joint in the listed order (``R = R_first @ R_second @ R_third``).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import torch

from ..body.rotations import euler_to_matrix
from .source import MotionFormatError, SourceMotion

# "cmu": the ASF length unit (inch / 0.45) that some CMU BVH conversions keep
UNIT_SCALES = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "cmu": 0.0254 / 0.45}
HEIGHT_RANGE = (1.4, 2.1)  # metres: what "auto" accepts as a standing adult
_CHANNELS = {f"{a}{k}": (k[0], a.upper()) for a in "xyz" for k in ("position", "rotation")}
_TOKEN = re.compile(r"[{}]|[^\s{}]+")
_CONTENT_START = ("HIERARCHY", ":", "#")  # a one-line string that is text, not a path
_NUMBER = re.compile(r"[+-]?(\d+\.?\d*([eE][+-]?\d+)?|\.\d+([eE][+-]?\d+)?)$")


# -- shared helpers (the ASF/AMC importer uses them too) -----------------------------------

def read_source(src, path: str | None = None) -> tuple[str, str]:
    """(text, path) from text, bytes, or a file path; ``path`` overrides the reported name."""
    if isinstance(src, (bytes, bytearray, memoryview)):
        return _decode(bytes(src)), path or "<bytes>"
    if isinstance(src, os.PathLike) or (isinstance(src, str) and "\n" not in src
                                         and not src.lstrip().startswith(_CONTENT_START)):
        p = Path(src)
        return _decode(p.read_bytes()), path or str(p)
    return src, path or "<string>"


def _decode(data: bytes) -> str:
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:  # old exporters write latin-1 joint names
        return data.decode("latin-1")


def euler_np(angles: np.ndarray, order: str, degrees: bool = True) -> np.ndarray:
    """numpy wrapper of :func:`euler_to_matrix` (float64 in, float64 out)."""
    t = torch.from_numpy(np.array(angles, dtype=np.float64))  # a copy: no negative strides
    return euler_to_matrix(t, order, degrees=degrees).numpy()


def fk_points(rot0: np.ndarray, trans0: np.ndarray, parents, end_sites: dict) -> np.ndarray:
    """Joint and end-site positions of one frame (numpy, any unit)."""
    J = len(parents)
    G = np.zeros((J, 3, 3))
    p = np.zeros((J, 3))
    for j, par in enumerate(parents):
        if par < 0:
            G[j], p[j] = rot0[j], trans0[j]
        else:
            G[j] = G[par] @ rot0[j]
            p[j] = p[par] + G[par] @ trans0[j]
    ends = [p[j] + G[j] @ np.asarray(o, float) for j, o in end_sites.items()]
    return np.concatenate([p, np.reshape(ends, (-1, 3))], axis=0)


def extent(points: np.ndarray) -> float:
    """Size of a body in its own units: the largest axis-aligned extent (height or span).

    Skips point 0, the root: some rigs (Bandai's joint_Root) keep it on the ground at the
    origin while the hips walk away from it.
    """
    points = points[1:] if len(points) > 1 else points
    return float((points.max(0) - points.min(0)).max()) if len(points) else 0.0


def choose_scale(unit, sizes: list[float], bases: dict | None = None) -> tuple[object, float]:
    """(unit label, metres per file unit) for body-size estimates ``sizes``, best first.

    "auto" prefers a unit under which every estimate is 1.4-2.1 m, then the first estimate
    that fits; a crouching frame 0 alone could otherwise pass for inches.
    """
    bases = bases or UNIT_SCALES
    if not isinstance(unit, str):
        return float(unit), float(unit)
    if unit != "auto":
        if unit not in bases:
            raise ValueError(f"unit must be 'auto', one of {sorted(bases)} or a float")
        return unit, float(bases[unit])
    lo, hi = HEIGHT_RANGE
    best, best_key = None, (0, 0)
    for label, s in bases.items():
        fits = [lo <= size * s <= hi for size in sizes]
        key = (sum(fits), -fits.index(True) if any(fits) else 0)
        if key > best_key:
            best, best_key = label, key
    if best is None:  # nothing fits: the unit nearest to 1.75 m
        size = next((s for s in sizes if s > 0), 1.0)
        best = min(bases, key=lambda k: abs(np.log(max(size * bases[k], 1e-12) / 1.75)))
    return best, float(bases[best])


# -- hierarchy -------------------------------------------------------------------------------

class _Skeleton:
    def __init__(self):
        self.names: list[str] = []
        self.parents: list[int] = []
        self.offsets: list = []
        self.channels: list[list[tuple[str, str]]] = []
        self.end_sites: dict[int, np.ndarray] = {}


def _parse_hierarchy(text: str, path: str) -> _Skeleton:
    toks = [(m.group(), i) for i, line in enumerate(text.split("\n"), 1)
            for m in _TOKEN.finditer(line)]
    last_line = text.count("\n") + 1
    sk = _Skeleton()
    if not toks or toks[0][0].upper() != "HIERARCHY":
        raise MotionFormatError(path, toks[0][1] if toks else 1, "expected HIERARCHY")
    stack: list[int] = []  # open joints; -1 marks an open End Site
    i, closed_root = 1, False

    def err(k, msg):
        raise MotionFormatError(path, toks[min(k, len(toks) - 1)][1] if toks else 1, msg)

    def numbers(k, n, what):
        vals = []
        for m in range(k, k + n):
            if m >= len(toks) or toks[m][1] != toks[k - 1][1] or not _NUMBER.match(toks[m][0]):
                err(min(m, len(toks) - 1), f"{what} needs {n} numbers")
            vals.append(float(toks[m][0]))
        return vals

    while i < len(toks):
        tok, line = toks[i]
        key = tok.upper()
        if closed_root:
            err(i, f"unexpected {tok!r} after the root's closing brace (a second ROOT?)")
        if key in ("ROOT", "JOINT", "END"):
            if key == "ROOT" and sk.names:
                err(i, "a second ROOT inside the hierarchy")
            if key != "ROOT" and (not stack or stack[-1] < 0):
                err(i, f"{tok} outside a joint")
            j = i + 1
            words = []
            while j < len(toks) and toks[j][1] == line and toks[j][0] != "{":
                words.append(toks[j][0])
                j += 1
            if key == "END" and [w.upper() for w in words] != ["SITE"]:
                err(i, "expected 'End Site'")
            if not words:
                err(i, f"{tok} without a name")
            if j >= len(toks) or toks[j][0] != "{":
                err(min(j, len(toks) - 1), f"expected '{{' after {tok} {' '.join(words)}")
            if key == "END":
                stack.append(-1)
                sk.end_sites[stack[-2]] = np.zeros(3)
            else:
                sk.names.append(" ".join(words))
                sk.parents.append(stack[-1] if stack else -1)
                sk.offsets.append(None)
                sk.channels.append([])
                stack.append(len(sk.names) - 1)
            i = j + 1
        elif key == "OFFSET":
            if not stack:
                err(i, "OFFSET outside a joint")
            vals = numbers(i + 1, 3, "OFFSET")
            if stack[-1] < 0:
                sk.end_sites[stack[-2]] = np.array(vals)
            else:
                sk.offsets[stack[-1]] = vals
            i += 4
        elif key == "CHANNELS":
            if not stack or stack[-1] < 0:
                err(i, "CHANNELS outside a joint")
            if i + 1 >= len(toks) or not toks[i + 1][0].isdigit():
                err(i, "CHANNELS needs a count")
            n = int(toks[i + 1][0])
            chans = []
            for m in range(i + 2, i + 2 + n):
                if m >= len(toks) or toks[m][0].lower() not in _CHANNELS:
                    got = toks[m][0] if m < len(toks) else "end of file"
                    err(min(m, len(toks) - 1), f"unknown channel {got!r} (CHANNELS {n})")
                chans.append(_CHANNELS[toks[m][0].lower()])
            sk.channels[stack[-1]] = chans
            i += 2 + n
        elif tok == "}":
            if not stack:
                err(i, "unbalanced braces: unexpected '}'")
            j = stack.pop()
            if j >= 0 and sk.offsets[j] is None:
                err(i, f"joint {sk.names[j]!r} has no OFFSET")
            closed_root = not stack
            i += 1
        else:
            err(i, f"unexpected token {tok!r}")
    if stack:
        open_name = "End Site" if stack[-1] < 0 else sk.names[stack[-1]]
        raise MotionFormatError(path, last_line,
                                f"unbalanced braces: {len(stack)} unclosed '{{' ({open_name})")
    if not sk.names:
        raise MotionFormatError(path, last_line, "no ROOT in HIERARCHY")
    return sk


# -- motion ----------------------------------------------------------------------------------

def _header_line(text: str, pos: int, line: int, pattern: str, what: str, path: str):
    """Next non-blank line from ``pos``; returns (match, end position, its line number)."""
    while True:
        end = text.find("\n", pos)
        end = len(text) if end < 0 else end
        s = text[pos:end].strip()
        if s:
            m = re.fullmatch(pattern, s, flags=re.IGNORECASE)
            if not m:
                raise MotionFormatError(path, line, f"expected '{what}', got {s[:40]!r}")
            return m, end + 1, line
        if end >= len(text):
            raise MotionFormatError(path, line, f"missing '{what}'")
        pos, line = end + 1, line + 1


def _parse_frames(data: str, first_line: int, n: int, c: int, path: str) -> np.ndarray:
    """(n, c) values from the frame lines; every frame must be one line of c numbers."""
    b = np.frombuffer(data.encode("utf-8"), np.uint8)
    ws = b <= 32
    starts = np.flatnonzero(~ws & np.concatenate(([True], ws[:-1])))
    newlines = np.flatnonzero(b == 10)
    counts = np.bincount(np.searchsorted(newlines, starts), minlength=len(newlines) + 1)
    lines = np.flatnonzero(counts)  # non-blank lines, 0-based within data
    bad = np.flatnonzero(counts[lines[:n]] != c)
    if len(bad):
        k = lines[bad[0]]
        raise MotionFormatError(path, first_line + int(k),
                                f"frame {bad[0] + 1}: expected {c} values, found {counts[k]}")
    if len(lines) < n:
        at = first_line + (int(lines[-1]) + 1 if len(lines) else 0)
        raise MotionFormatError(path, at, f"truncated: Frames: {n} but only {len(lines)} "
                                          "frame lines")
    if len(lines) > n:
        raise MotionFormatError(path, first_line + int(lines[n]),
                                f"more frame lines ({len(lines)}) than Frames: {n}")
    if n == 0:
        return np.zeros((0, c))
    try:
        vals = np.fromstring(data, sep=" ")
    except (ValueError, DeprecationWarning):
        vals = None
    if vals is None or vals.size != n * c:
        for k, line in enumerate(data.split("\n")):
            for tok in line.split():
                if not _NUMBER.match(tok) and tok.lower() not in ("nan", "inf", "-inf"):
                    raise MotionFormatError(path, first_line + k,
                                            f"non-numeric value {tok[:30]!r}")
        raise MotionFormatError(path, first_line, "unreadable MOTION data")
    vals = vals.reshape(n, c)
    finite = np.isfinite(vals)
    if not finite.all():
        f = int(np.flatnonzero(~finite.all(1))[0])
        raise MotionFormatError(path, first_line + int(lines[f]),
                                f"frame {f + 1}: NaN or infinite value")
    return vals


def load_bvh(text_or_path, name: str | None = None, path: str | None = None,
             unit="auto") -> SourceMotion:
    """Read a BVH file (path, text or bytes) into a :class:`SourceMotion` in metres.

    ``unit`` is "auto", "m", "cm", "mm", "inch", "cmu" (inch/0.45) or metres per file unit;
    "auto" picks the one that makes the subject 1.4-2.1 m across (the rest skeleton's and
    frame 0's largest extent).
    """
    text, path = read_source(text_or_path, path)
    mm = re.search(r"^[ \t]*MOTION[ \t]*\r?$", text, flags=re.MULTILINE)
    if mm is None:
        raise MotionFormatError(path, text.count("\n") + 1, "missing MOTION section")
    sk = _parse_hierarchy(text[:mm.start()], path)
    line = text.count("\n", 0, mm.start()) + 2
    pos = text.find("\n", mm.start())
    pos = len(text) if pos < 0 else pos + 1
    m, pos, ln = _header_line(text, pos, line, r"Frames\s*:\s*(\d+)", "Frames: N", path)
    nframes = int(m.group(1))
    m, pos, ln = _header_line(text, pos, ln + 1, r"Frame\s*Time\s*:\s*(\S+)",
                              "Frame Time: dt", path)
    try:
        dt = float(m.group(1))
    except ValueError:
        dt = float("nan")
    if not (np.isfinite(dt) and dt > 0):
        raise MotionFormatError(path, ln, f"bad Frame Time {m.group(1)!r}")

    J = len(sk.names)
    ncols = sum(len(ch) for ch in sk.channels)
    vals = _parse_frames(text[pos:], ln + 1, nframes, ncols, path)
    offsets = np.asarray(sk.offsets, dtype=np.float64)
    rot = np.broadcast_to(np.eye(3), (nframes, J, 3, 3)).copy()
    trans = np.broadcast_to(offsets, (nframes, J, 3)).copy()
    groups: dict[str, tuple[list[int], list[list[int]]]] = {}
    pj, pa, pc = [], [], []
    col = 0
    for j, chans in enumerate(sk.channels):
        order, cols = "", []
        for kind, axis in chans:
            if kind == "p":
                pj.append(j), pa.append("XYZ".index(axis)), pc.append(col)
            else:
                order += axis
                cols.append(col)
            col += 1
        if order:
            js, cs = groups.setdefault(order, ([], []))
            js.append(j), cs.append(cols)
    for order, (js, cs) in groups.items():
        rot[:, js] = euler_np(vals[:, np.asarray(cs)], order)
    if pj:
        trans[:, np.asarray(pj), np.asarray(pa)] = vals[:, np.asarray(pc)]

    sizes = [extent(fk_points(np.broadcast_to(np.eye(3), (J, 3, 3)), offsets,
                              sk.parents, sk.end_sites))]
    if nframes:
        sizes.append(extent(fk_points(rot[0], trans[0], sk.parents, sk.end_sites)))
    label, scale = choose_scale(unit, sizes)
    fps = 1.0 / dt
    fps = float(round(fps)) if abs(fps - round(fps)) < 1e-2 else fps
    return SourceMotion(
        name=name or (Path(path).stem if not path.startswith("<") else "motion"),
        path=path,
        joint_names=sk.names,
        parents=list(sk.parents),
        offsets=offsets * scale,
        local_rot=rot.astype(np.float32),
        local_trans=(trans * scale).astype(np.float32),
        fps=fps,
        end_sites={j: np.asarray(o, float) * scale for j, o in sk.end_sites.items()},
        meta={"format": "bvh", "unit": label, "scale_to_m": scale,
              "extent_m": sizes[-1] * scale, "frame_time": dt, "source_fps": fps},
    )
