"""``fip-bridge bench model|server|train``: speed measurements that print medians (the
project keeps timing out of unit tests). ``model`` times the network's streaming step
(``fip_bridge.model.bench``); ``server`` the live server (``fip_bridge.server.bench``,
imported only when asked for); ``train`` one training step, float32 against bfloat16
(``fip_bridge.train.bench_train``)."""

from __future__ import annotations

import argparse
import importlib
import json
import sys


def _run_model(args) -> int:
    from ..model.bench import run_bench
    result = run_bench(args.checkpoint, frames=args.frames, performers=args.performers,
                       warmup=args.warmup, rounds=args.rounds)
    text = result.pop("text")
    print(json.dumps(result, indent=2) if args.json else text)
    return 0


def _run_train(args) -> int:
    from ..train.bench_train import run_train_bench, text
    r = run_train_bench(args.batch, args.window, args.rounds, args.threads, args.device,
                        args.compile)
    print(json.dumps(r, indent=2) if args.json else text(r))
    return 0


def _run_server(args) -> int:
    try:
        server_bench = importlib.import_module("fip_bridge.server.bench")
    except ModuleNotFoundError as e:
        print(f"fip-bridge bench server: the server benchmark is not installed ({e.name} is "
              "missing); `fip-bridge bench model` times the network alone", file=sys.stderr)
        return 2
    p = argparse.ArgumentParser(prog="fip-bridge bench server",
                                description="the live server's latency and capacity")
    server_bench.add_arguments(p)
    return server_bench.run(p.parse_args(args.rest)) or 0


def register(sub) -> None:
    bench = sub.add_parser("bench", help="speed: the model's streaming step, the live server, "
                           "a training step")
    actions = bench.add_subparsers(dest="action", required=True)
    m = actions.add_parser("model", help="streaming step time per frame (median, p99) for 1, 8 "
                           "and 32 performers on one CPU core: eager, fast, ONNX Runtime and "
                           "the TransPose-style peer")
    m.add_argument("--checkpoint", help="a FIP checkpoint, or 'default' (random weights if "
                   "omitted: the speed does not depend on them)")
    m.add_argument("--frames", type=int, default=300, help="timed frames per measurement")
    m.add_argument("--warmup", type=int, default=20, help="untimed frames per round")
    m.add_argument("--rounds", type=int, default=3, help="the frames are split into rounds "
                   "that visit every runner in turn (fair under changing load)")
    m.add_argument("--performers", type=int, nargs="+", default=[1, 8, 32],
                   help="batch sizes (performers per step)")
    m.add_argument("--json", action="store_true", help="print one JSON object")
    m.set_defaults(func=_run_model)
    t = actions.add_parser("train", help="one training step's wall time, float32 against "
                           "bfloat16 autocast (train --amp)")
    t.add_argument("--batch", type=int, default=6)
    t.add_argument("--window", type=int, default=1200)
    t.add_argument("--rounds", type=int, default=3)
    t.add_argument("--threads", type=int, default=1)
    t.add_argument("--device", default="cpu")
    t.add_argument("--compile", action="store_true", help="also time both through "
                   "torch.compile (its compile time reported apart)")
    t.add_argument("--json", action="store_true")
    t.set_defaults(func=_run_train)
    s = actions.add_parser("server", help="the live server's latency and capacity over real "
                           "sockets (options: fip-bridge bench server --help)", add_help=False,
                           prefix_chars="+")   # every argument passes through to the server bench
    s.add_argument("rest", nargs=argparse.REMAINDER)
    s.set_defaults(func=_run_server)
