"""``fip-bridge evaluate``: score a checkpoint with the paper's metrics (SIP, Ang, Aang, Pos,
Mesh, Jitter), per corpus and overall; see ``fip_bridge.train.evaluate``."""

from __future__ import annotations

import json


def _run(args) -> int:
    import torch
    from ..train.evaluate import evaluate_checkpoint
    if args.threads:
        torch.set_num_threads(args.threads)
    if not args.source and not args.data:
        raise ValueError("give --source PATH... (motion files, AMASS .npz, DIP-IMU .pkl) "
                         "or --data DIR (a dataset folder)")
    result = evaluate_checkpoint(args.checkpoint, sources=args.source, data=args.data,
                                 split=args.split, seed=args.seed, limit=args.limit,
                                 average_shape=args.average_shape, report=args.report,
                                 smpl_model=args.smpl_model, joint_map=args.joint_map,
                                 progress=not (args.quiet or args.json),
                                 acc_smoothing=args.acc_smoothing, performers=args.performers,
                                 corpus=args.corpus, own_only=args.own_only,
                                 runner=args.runner, threads=args.threads or 1)
    text = result.pop("text")
    print(json.dumps(result) if args.json else text)
    return 0


def register(sub) -> None:
    from ..model.runners import RUNNERS
    p = sub.add_parser("evaluate", help="score a checkpoint with the paper's metrics "
                       "(SIP, Ang, Aang, Pos, Mesh, Jitter) per corpus and overall")
    p.add_argument("--checkpoint", default="default", help="a checkpoint file, or 'default' "
                   "(the model shipped in the package)")
    p.add_argument("--source", nargs="+", help="motion files, folders or archives (BVH, "
                   "ASF/AMC, AMASS .npz with --smpl-model, DIP-IMU .pkl): built into an "
                   "evaluation set as the dataset builder does, subjects' own skeletons")
    p.add_argument("--data", help="a dataset folder (fip-bridge dataset build) instead of --source")
    p.add_argument("--split", default="test", choices=("train", "val", "test"))
    p.add_argument("--seed", type=int, default=0, help="the corruption model's seed (--source)")
    p.add_argument("--limit", type=int, help="at most this many sequences")
    p.add_argument("--acc-smoothing", type=int, metavar="N", help="synthesise acceleration "
                   "with a +-N-frame stencil: 1 is instantaneous, as a real IMU (the realistic "
                   "test), 4 the smoothed synthesis of the peers (default: 4 with --source, the "
                   "stored sensors with --data)")
    p.add_argument("--corpus", help="with --data: only this corpus (e.g. bandai-1)")
    p.add_argument("--own-only", action="store_true", help="with --data: only the clips as "
                   "captured (the subject's own skeleton, not mirrored)")
    p.add_argument("--performers", choices=("train", "val", "test"), help="with --source: "
                   "only the performers in this split for the shipped model (test: the "
                   "held-out people and anyone the training corpus never had, e.g. other "
                   "CMU subjects)")
    p.add_argument("--average-shape", action="store_true", help="feed the body table's mean "
                   "measurements (per sex) instead of each performer's (the paper's ablation)")
    p.add_argument("--smpl-model", help="an SMPL model file (.npz or .pkl) for AMASS motion "
                   "and DIP-IMU ground truth")
    p.add_argument("--joint-map", help="a joint-map JSON for a rig the built-in maps don't know")
    p.add_argument("--report", metavar="DIR", help="write per_joint.csv and violin plots here")
    p.add_argument("--threads", type=int, help="torch CPU threads (default: torch's)")
    p.add_argument("--runner", choices=RUNNERS, default="eager",
                   help="the streaming runner to score: eager (the reference, default) or one "
                   "the server runs (auto, onnx-int8, onnx, fast: see serve --runner)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_run)
