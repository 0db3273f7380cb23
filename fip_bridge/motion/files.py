"""Walk files, folders and tar archives of BVH / ASF / AMC motion; load them with metadata.

Archives are streamed (``tarfile.open(p, "r:*")`` iterated in order), never extracted; an
``.amc`` whose ``.asf`` comes later in the archive waits in memory until it arrives.
"""

from __future__ import annotations

import os
import re
import tarfile
from pathlib import Path, PurePosixPath
from typing import Callable, Iterator

from .asf_amc import AsfSkeleton, load_amc, load_asf
from .bvh import load_bvh
from .source import MotionFormatError, SourceMotion

MOTION_SUFFIXES = (".bvh", ".asf", ".amc")
_TAR_SUFFIXES = (".tar", ".tar.gz", ".tgz", ".tar.xz", ".txz", ".tar.bz2", ".tbz2")
ARCHIVE_SEP = "::"  # "archive.tar.xz::member/path.bvh"
LICENCES = {"cmu-asfamc": "CMU", "cmu-bvh": "CMU", "cmu-dance": "CMU",
            "bandai-1": "CC-BY-NC-4.0", "bandai-2": "CC-BY-NC-4.0", "reactidle": "MIT",
            "hdm05": "CC-BY-SA-3.0"}

Opener = Callable[[], bytes]


def _is_motion(name: str) -> bool:
    return name.lower().endswith(MOTION_SUFFIXES)


def _as_list(paths) -> list:
    if isinstance(paths, (str, os.PathLike)):
        return [paths]
    return list(paths)


def iter_motion_files(paths) -> Iterator[tuple[str, Opener]]:
    """(member name, opener returning the bytes) for every motion file under ``paths``.

    ``paths``: a file, a folder (searched recursively, sorted, .asf before .amc) or a tar
    archive, or a list of them. For archives the opener is cheap only until the iterator
    moves on (reading an earlier member re-decompresses the stream).
    """
    for p in _as_list(paths):
        p = Path(p)
        if p.is_dir():
            files = [f for f in p.rglob("*") if f.is_file() and _is_motion(f.name)]
            files.sort(key=lambda f: (str(f.parent), not f.name.lower().endswith(".asf"),
                                      f.name))
            for f in files:
                yield str(f), f.read_bytes
        elif p.is_file() and _is_motion(p.name):
            yield str(p), p.read_bytes
        elif p.name.lower().endswith(_TAR_SUFFIXES) or (p.is_file() and tarfile.is_tarfile(p)):
            with tarfile.open(p, "r:*") as tf:
                for m in tf:
                    if m.isfile() and _is_motion(m.name):
                        yield f"{p}{ARCHIVE_SEP}{m.name}", _member_opener(tf, m)
        elif p.is_file():
            raise ValueError(f"{p}: neither a motion file nor a tar archive")
        else:
            raise FileNotFoundError(p)


def _member_opener(tf: tarfile.TarFile, m: tarfile.TarInfo) -> Opener:
    def opener() -> bytes:
        f = tf.extractfile(m)
        return f.read() if f is not None else b""
    return opener


def _inner(name: str) -> PurePosixPath:
    """The path inside its archive (or the file path), '/'-separated."""
    return PurePosixPath(name.split(ARCHIVE_SEP)[-1].replace("\\", "/"))


def guess_meta(name: str) -> dict:
    """corpus / subject / licence guessed from a member name.

    Bandai names are ``dataset-{1,2}_{content}_{style}_{take}.bvh``; CMU ones
    ``{subject}_{take}`` (or a path containing "cmu"); ``cmu-dance/{salsa,indian,martial}/
    NN.bvh`` (no subject ids: each style is one group, since CMU's salsa takes are one
    couple's, subjects 60/61, and its Indian dance one dancer's); ReActIdle
    ``reactidle/.../NNN_{acted,genuine}.bvh`` (NNN is the person); HDM05
    ``HDM_{actor}_{class}_{take}_120.amc`` (and the actor's ``HDM_{actor}.asf``); anything
    else "custom".
    """
    full = name.replace("\\", "/").lower()
    p = _inner(name)
    stem, ext = p.stem, p.suffix.lower()
    meta: dict = {"corpus": "custom", "subject": None, "licence": None}
    bandai = re.match(r"dataset-([12])_(.+)_([^_]+)_(\d+)$", stem)
    cmu = re.match(r"(\d+)_(\d+)$", stem)
    dance = re.search(r"cmu-dance/(salsa|indian|martial)/", full)
    idle = re.match(r"(\d+)_(acted|genuine)$", stem)
    hdm = re.match(r"hdm_([a-z]+)(?:_(.+)_(\d+)_\d+)?$", stem.lower())
    if hdm and ext in (".amc", ".asf"):
        meta.update(corpus="hdm05", subject=hdm.group(1), licence=LICENCES["hdm05"])
        if hdm.group(2):
            meta.update(content=hdm.group(2), take=hdm.group(3))
        return meta
    if dance and ext == ".bvh":
        meta.update(corpus="cmu-dance", subject=dance.group(1), style=dance.group(1),
                    licence=LICENCES["cmu-dance"])
        return meta
    if idle and ext == ".bvh" and "reactidle" in full:
        meta.update(corpus="reactidle", subject=idle.group(1), style=idle.group(2),
                    licence=LICENCES["reactidle"])
        return meta
    if bandai and ext == ".bvh":
        # Bandai files carry no actor id: the style word stands in for the subject
        meta.update(corpus=f"bandai-{bandai.group(1)}", subject=bandai.group(3),
                    content=bandai.group(2), style=bandai.group(3), take=bandai.group(4))
    elif ext in (".amc", ".asf") and (cmu or "cmu" in full or re.fullmatch(r"\d+", stem)):
        meta["corpus"] = "cmu-asfamc"
    elif ext == ".bvh" and (cmu or "cmu" in full):
        meta["corpus"] = "cmu-bvh"
    if meta["corpus"].startswith("cmu"):
        folder = p.parent.name
        meta["subject"] = (cmu.group(1) if cmu else stem if stem.isdigit()
                           else folder if folder.isdigit() else None)
    meta["licence"] = LICENCES.get(meta["corpus"])
    return meta


def _finish(motion: SourceMotion, name: str) -> SourceMotion:
    motion.meta.update(guess_meta(name))
    motion.meta["source_fps"] = motion.fps
    return motion


def _raise(path, exc):
    raise exc


def load_motions(paths, on_error: Callable[[str, Exception], None] | None = None,
                 amc_fps: float = 120) -> Iterator[SourceMotion]:
    """Every clip under ``paths`` as a :class:`SourceMotion` with ``meta`` filled in.

    Each ``.amc`` is paired with the ``.asf`` of its folder (``02/02.asf`` for
    ``02/02_01.amc``; the only one there otherwise). A file that fails calls
    ``on_error(path, exception)`` and loading goes on; without ``on_error`` it raises.
    """
    on_error = on_error or _raise
    skeletons: dict[str, dict[str, AsfSkeleton | Exception]] = {}  # folder -> stem -> asf
    waiting: dict[str, list[tuple[str, bytes]]] = {}  # folder -> amc still lacking an asf

    def asf_for(folder: str, stem: str):
        found = skeletons.get(folder, {})
        key = stem.split("_")[0]
        if key in found:
            return found[key]
        return next(iter(found.values())) if len(found) == 1 else None

    def load_one_amc(name: str, data: bytes, sk):
        if isinstance(sk, Exception):
            raise MotionFormatError(name, None, f"its skeleton failed to load: {sk}")
        return _finish(load_amc(data, sk, fps=amc_fps, path=name), name)

    def flush(folder: str):
        still = []
        for amc_name, data in waiting.pop(folder, []):
            sk = asf_for(folder, _inner(amc_name).stem)
            if sk is None:
                still.append((amc_name, data))
                continue
            try:
                yield load_one_amc(amc_name, data, sk)
            except Exception as e:
                on_error(amc_name, e)
        if still:
            waiting[folder] = still

    for name, opener in iter_motion_files(paths):
        p = _inner(name)
        slashed = name.replace("\\", "/")
        folder = slashed.rsplit("/", 1)[0] if "/" in slashed else ""
        ext = p.suffix.lower()
        if ext == ".asf":
            try:
                sk = load_asf(opener(), path=name)
            except Exception as e:  # stored, so its AMCs report it too
                sk = e
                on_error(name, e)
            skeletons.setdefault(folder, {})[p.stem] = sk
            yield from flush(folder)
            continue
        try:
            if ext == ".bvh":
                motion = _finish(load_bvh(opener(), path=name), name)
            else:
                sk = asf_for(folder, p.stem)
                if sk is None:  # its .asf may come later in the archive
                    waiting.setdefault(folder, []).append((name, opener()))
                    continue
                motion = load_one_amc(name, opener(), sk)
        except Exception as e:
            on_error(name, e)
            continue
        yield motion
    for folder, items in waiting.items():
        for amc_name, _ in items:
            on_error(amc_name, MotionFormatError(amc_name, None,
                                                 "no .asf skeleton in its folder"))
