"""``fip-bridge demo``: the whole server with no hardware: the bundled recording (a CMU walk
synthesised into six raw sensors, ``fip_bridge/server/demo_clip.py``) replayed in a loop
through a live calibration and the model, to the WebSocket, the viewer and VMC."""

from __future__ import annotations


def register(sub) -> None:
    from ..model.runners import RUNNERS, threads_arg
    p = sub.add_parser("demo", help="serve the bundled demo clip (no hardware needed): "
                       "calibrates on its T-pose, loops, prints where to connect")
    p.add_argument("--checkpoint", default="default", help="PATH or 'default' (the shipped model)")
    p.add_argument("--recording", help="play this .fiprec instead of the bundled clip")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8765)
    p.add_argument("--token")
    p.add_argument("--allow-origin", action="append", default=[], metavar="ORIGIN",
                   help="also accept WebSockets from pages of this origin (repeatable)")
    p.add_argument("--vmc", default="127.0.0.1:39539", help="VMC receiver HOST:PORT ('off': none)")
    p.add_argument("--translation", action="store_true", help="gait-based root translation")
    p.add_argument("--seconds", type=float, help="stop after this long (default: until Ctrl-C)")
    p.add_argument("--threads", type=threads_arg, default="auto", help="the model step's threads "
                   "(ONNX Runtime and torch); auto: 1, and 2 from 16 performers on")
    p.add_argument("--runner", choices=RUNNERS, default="auto")
    p.set_defaults(func=_run)


def demo_config(args):
    from ..server.config import (PerformerConfig, ServerConfig, check_measurements, check_server,
                                 default_sites)
    from ..server.demo_clip import DEMO_PATH
    from ..server.recording import read_header
    path = args.recording or str(DEMO_PATH)
    header = read_header(path)
    perf = header["performers"][0]
    meas = dict(zip(("sex", "height", "arm", "leg"), perf["measurements"]))
    cfg = ServerConfig(host=args.host, port=args.port, token=args.token,
                       translation=args.translation, calibration_dir="",
                       allow_origins=list(getattr(args, "allow_origin", None) or []),
                       performers=[PerformerConfig(0, perf["name"], check_measurements(meas),
                                                   default_sites(0))],
                       inputs=[{"type": "replay", "name": "replay", "path": path, "loop": True}])
    check_server(cfg, "--")
    if args.vmc != "off":
        host, _, port = args.vmc.rpartition(":")
        cfg.outputs.append({"type": "vmc", "name": "vmc", "host": host or "127.0.0.1",
                            "port": int(port)})
    return cfg, header


def _run(args) -> int:
    import asyncio
    import logging
    import torch
    from ..outputs.protocol import Calibrate
    from ..server.app import run_server
    from ..server.frame_graph import load_stream
    from .serve import listen_errors, print_endpoints
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    logging.getLogger("websockets").setLevel(logging.WARNING)  # not a line per connection
    from ..model.runners import step_threads
    torch.set_num_threads(step_threads(args.threads)[0])
    cfg, header = demo_config(args)
    stream = load_stream(args.checkpoint, args.runner, args.threads)
    hold = float(header.get("hold_s", 3.0))
    print(f"demo: {header.get('source', 'recording')}; calibrating on its {hold:g} s T-pose")
    # the clip opens with the T-pose hold: calibrate on most of it, right away
    cal = Calibrate(0, "tpose", countdown_s=0.25, hold_s=max(0.5, hold - 0.75))
    with listen_errors(cfg):
        asyncio.run(run_server(cfg, stream, args.seconds, on_started=print_endpoints,
                               commands=[cal]))
    return 0
