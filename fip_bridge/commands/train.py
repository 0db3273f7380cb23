"""``fip-bridge train``: see ``fip_bridge.train.train``."""

from __future__ import annotations

import json


def register(sub) -> None:
    from ..train.train import ABLATIONS, TrainConfig
    d = TrainConfig()
    p = sub.add_parser("train", help="train FIP (or an ablation / the TransPose-style peer) on a "
                       "dataset; resumable; runs under torchrun for DDP")
    p.add_argument("--data", required=True, help="a dataset folder (fip-bridge dataset build)")
    p.add_argument("--out", required=True, help="checkpoint to write (OUT.train.pt, "
                   "OUT.metrics.jsonl and OUT.png beside it)")
    p.add_argument("--arch", choices=["fip", "transpose"], default=d.arch)
    p.add_argument("--ablation", choices=sorted(ABLATIONS), default=d.ablation)
    p.add_argument("--epochs", type=float, default=d.epochs)
    p.add_argument("--batch", type=int, default=d.batch, help="windows per step per process")
    p.add_argument("--window", type=int, default=d.window, help="frames per window")
    p.add_argument("--lr", type=float, default=d.lr)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--max-minutes", type=float, default=d.max_minutes,
                   help="stop resumably after this wall time (0: run to the end)")
    p.add_argument("--threads", type=int, default=d.threads)
    p.add_argument("--family-weights", default=d.family_weights,
                   help="window draw shares per corpus family, e.g. 'cmu=0.5,bandai=0.35' (the "
                   "rest by frames; '' draws by frames only; default %(default)s)")
    p.add_argument("--device", default=d.device, help="cpu or cuda (default %(default)s)")
    p.add_argument("--amp", action="store_true", help="bfloat16 autocast: on CUDA, and on CPUs with AMX / AVX-512 "
                   "bf16 (2.3x faster steps on the project's Xeon, same accuracy: model card)")
    p.add_argument("--speed-range", type=float, nargs=2, metavar=("LO", "HI"),
                   default=d.speed_range, help="playback-speed augmentation: each window at a "
                   "log-uniform speed in [LO, HI], e.g. 0.8 1.25 (default off)")
    p.add_argument("--body-mixing", type=float, default=d.body_mixing, metavar="SHARE",
                   help="upper/lower-body mixing: this share of the windows (0-1) puts another "
                   "clip's upper body on the window's legs and root, sensors synthesised anew "
                   "(default 0: off)")
    p.add_argument("--init", default=d.init, metavar="CHECKPOINT",
                   help="start from these weights (a fine-tune; 'default' = the shipped model) "
                   "with a fresh optimiser and learning-rate schedule")
    p.add_argument("--checkpoint-every", type=int, default=d.checkpoint_every)
    p.add_argument("--max-sequences", type=int, help="use only the first N sequences (quick tries)")
    p.add_argument("--resume", action="store_true", help="continue from OUT.train.pt")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_run)


def _run(args) -> int:
    import sys
    import torch
    from ..train.train import TrainConfig, train
    amx = getattr(torch.cpu, "_is_amx_tile_supported", lambda: False)
    if args.device == "cpu" and not args.amp and not args.quiet and amx():
        print("train: this CPU has AMX: --amp (bfloat16) trains ~2x faster at the same accuracy",
              file=sys.stderr)
    cfg = TrainConfig(arch=args.arch, ablation=args.ablation, epochs=args.epochs,
                      batch=args.batch, window=args.window, lr=args.lr, seed=args.seed,
                      max_minutes=args.max_minutes, threads=args.threads,
                      checkpoint_every=args.checkpoint_every,
                      family_weights=args.family_weights, device=args.device, amp=args.amp,
                      speed_range=tuple(args.speed_range), body_mixing=args.body_mixing,
                      init=args.init)
    res = train(args.data, args.out, cfg, resume=args.resume, progress=not args.quiet,
                max_sequences=args.max_sequences)
    print(json.dumps(res))
    return 0
