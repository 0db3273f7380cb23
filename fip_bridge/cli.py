"""The ``fip-bridge`` command line. Each command imports its layer lazily, so the run-time
commands never load training-only packages."""

from __future__ import annotations

import argparse
import importlib
import json
import os
import pkgutil
import sys
from pathlib import Path

DEFAULT_MOCAP = Path(__file__).resolve().parents[1].parent / "shared" / "mocap"


def _default_sources() -> list[str]:
    if not DEFAULT_MOCAP.is_dir():
        raise SystemExit(f"no --source given and the open corpus is not at {DEFAULT_MOCAP}")
    return sorted(str(p) for p in DEFAULT_MOCAP.glob("*.tar.xz"))


def _cmd_dataset_build(args) -> int:
    from .train.dataset import build_dataset
    summary = build_dataset(args.source or _default_sources(), args.out, bodies=args.bodies,
                            seed=args.seed, joint_map=args.joint_map, workers=args.workers,
                            shard_frames=args.shard_frames, progress=not args.quiet,
                            limit=args.limit, smpl_model=args.smpl_model, mirror=args.mirror,
                            acc_smoothing=tuple(args.acc_smoothing))
    print(json.dumps(summary, indent=2) if args.json else summary["text"])
    return 0


def _cmd_dataset_inspect(args) -> int:
    from .train.shards import inspect_dataset
    report = inspect_dataset(args.dir)
    print(json.dumps(report, indent=2) if args.json else report["text"])
    return 0


def _cmd_bodies_build(args) -> int:
    from .train.bodies import build_bodies
    build_bodies(args.n, args.seed, args.out, progress=not args.quiet)
    return 0


def _cmd_motion_check(args) -> int:
    from .train.fidelity import check_sources
    if args.write_map and os.path.exists(args.write_map):
        print(f"motion check: {args.write_map} exists; not overwriting it", file=sys.stderr)
        return 2
    report = check_sources(args.source or _default_sources(), joint_map=args.joint_map,
                           limit=args.limit, write_map=args.write_map)
    print(json.dumps(report, indent=2) if args.json else report["text"])
    return 0


def _cmd_motion_agree(args) -> int:
    from .train.agree import agree
    report = agree(args.a, args.b, args.joint_map_a, args.joint_map_b)
    print(json.dumps(report, indent=2) if args.json else report["text"])
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fip-bridge", description="Real-time full-body pose from "
                                "six IMUs and four body measurements (Fast Inertial Poser).")
    sub = p.add_subparsers(dest="command", required=True)

    ds = sub.add_parser("dataset", help="build or inspect a training dataset").add_subparsers(
        dest="action", required=True)
    b = ds.add_parser("build", help="import, retarget, synthesise IMUs and write shards")
    b.add_argument("--source", nargs="+", help="motion files, folders or .tar/.tar.xz archives "
                   "(default: all of ../shared/mocap)")
    b.add_argument("--out", required=True, help="output folder")
    b.add_argument("--bodies", type=int, default=1,
                   help="body-table bodies paired with each clip, besides the subject's own (default 1)")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--mirror", action="store_true",
                   help="also each clip's left-right mirror image (a new sequence of the same performer)")
    b.add_argument("--acc-smoothing", type=int, nargs="+", default=[4], metavar="N",
                   help="acceleration stencils (+-N frames) to draw from per sequence: 1 is "
                   "instantaneous like a real IMU, 4 the peers' smoothed synthesis (default 4)")
    b.add_argument("--joint-map", help="a joint-map JSON for a rig the built-in maps don't know")
    b.add_argument("--workers", type=int, default=2)
    b.add_argument("--shard-frames", type=int, default=200_000)
    b.add_argument("--limit", type=int, help="stop after this many clips (for quick tries)")
    b.add_argument("--smpl-model", help="an SMPL model file (.npz, or .pkl read without "
                   "unpickling code), needed for AMASS .npz sources")
    b.add_argument("--json", action="store_true")
    b.add_argument("--quiet", action="store_true")
    b.set_defaults(func=_cmd_dataset_build)
    i = ds.add_parser("inspect", help="clips, frames, hours, subjects and sanity statistics")
    i.add_argument("dir")
    i.add_argument("--json", action="store_true")
    i.set_defaults(func=_cmd_dataset_inspect)

    bo = sub.add_parser("bodies", help="the body-shape table").add_subparsers(
        dest="action", required=True)
    bb = bo.add_parser("build", help="generate the body table with anny (needs the [train] extra)")
    bb.add_argument("--n", type=int, default=2000)
    bb.add_argument("--seed", type=int, default=0)
    bb.add_argument("--out", default=str(Path(__file__).parent / "body" / "data" / "bodies.npz"))
    bb.add_argument("--quiet", action="store_true")
    bb.set_defaults(func=_cmd_bodies_build)

    mo = sub.add_parser("motion", help="motion import tools").add_subparsers(
        dest="action", required=True)
    mc = mo.add_parser("check", help="retarget fidelity per corpus (joint-position and "
                       "bone-direction error against the source)")
    mc.add_argument("--source", nargs="+")
    mc.add_argument("--joint-map")
    mc.add_argument("--limit", type=int, help="clips per corpus")
    mc.add_argument("--write-map", metavar="FILE", help="save the joint map the first clip used "
                    "(for a rig no built-in map knows: the one guessed from its joint names) "
                    "as JSON, to check and pass back with --joint-map")
    mc.add_argument("--json", action="store_true")
    mc.set_defaults(func=_cmd_motion_check)
    ma = mo.add_parser("agree", help="two exports of one take, time-aligned and scored against "
                       "each other (SIP, Ang, Pos, per joint): how a rig's retarget agrees with "
                       "a reference export")
    ma.add_argument("a", help="motion file (an .amc brings the .asf of its folder)")
    ma.add_argument("b", help="the reference export of the same take")
    ma.add_argument("--joint-map-a", help="joint-map JSON for A (default: built-in or guessed)")
    ma.add_argument("--joint-map-b", help="joint-map JSON for B")
    ma.add_argument("--json", action="store_true")
    ma.set_defaults(func=_cmd_motion_agree)

    from . import commands
    for mod in sorted(m.name for m in pkgutil.iter_modules(commands.__path__)):
        importlib.import_module(f"{commands.__name__}.{mod}").register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        return 130
    except (FileNotFoundError, ValueError, KeyError) as e:
        print(f"fip-bridge: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
