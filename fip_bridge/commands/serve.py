"""``fip-bridge serve``: the real-time server (``fip_bridge.server.app``)."""

from __future__ import annotations

from contextlib import contextmanager


def add_serve_arguments(p) -> None:
    """The flags ``serve`` and ``record run`` share; each overrides the config file."""
    from ..model.runners import RUNNERS, threads_arg
    p.add_argument("--config", help="a TOML file: performers, inputs, outputs (see "
                   "fip_bridge/server/config.py)")
    p.add_argument("--checkpoint", default="default", help="PATH or 'default' (the shipped model)")
    p.add_argument("--host", help="listen address (default 127.0.0.1; anything else exposes "
                   "the server to your network)")
    p.add_argument("--port", type=int, help="WebSocket and viewer port (default 8765)")
    p.add_argument("--token", help="WebSocket clients must connect with ?token=TOKEN")
    p.add_argument("--allow-origin", action="append", metavar="ORIGIN",
                   help="also accept WebSockets from pages of this origin, e.g. "
                   "https://show.example (repeatable; the server's own viewer and clients "
                   "without an Origin, such as Unity, are always accepted)")
    p.add_argument("--fps", type=float, help="model rate (default 60)")
    p.add_argument("--translation", nargs="?", const=True, choices=("gait", "contact"),
                   help="root translation: gait (the planted foot anchors the root) or contact "
                   "(also the shanks' stillness and the pelvis's acceleration through flight "
                   "phases); bare: the config's translation_method (default gait)")
    p.add_argument("--calibration-dir", help="where calibrations are saved and reloaded "
                   "(default ~/.fip-bridge/calibration; '' to keep none)")
    p.add_argument("--input", action="append", metavar="TYPE[:key=value,...]",
                   help="add an input, e.g. udp:port=9770, serial:port=/dev/ttyUSB0, "
                   "replay:path=take.fiprec,loop=true (repeatable)")
    p.add_argument("--output", action="append", metavar="TYPE[:key=value,...]",
                   help="add an output: vmc[:host=...,port=39539,rate_hz=60] or "
                   "vrchat[:host=...,port=9000,trackers=hip+left_foot+...] (repeatable)")
    p.add_argument("--measurements", nargs=4, type=float, metavar=("SEX", "HEIGHT", "ARM", "LEG"),
                   help="performer 0's body: sex (0 male, 1 female) and lengths in metres")
    p.add_argument("--calibrate", action="store_true", help="calibrate performer 0 at start "
                   "(3 s countdown, then hold a T-pose for 3 s)")
    p.add_argument("--assign", type=int, nargs="?", const=0, metavar="PERFORMER",
                   help="place sensors interactively: for each site of the performer (default "
                   "0) no sensor streams to, 'move the sensor on your left forearm now'; the "
                   "result is written to --config (or a new performers.toml)")
    p.add_argument("--threads", type=threads_arg, default="auto", help="the model step's threads "
                   "(ONNX Runtime and torch); auto: 1, and 2 from 16 performers on")
    p.add_argument("--runner", choices=RUNNERS, default="auto",
                   help="the model's step: onnx-int8 (ONNX Runtime, int8 matrix products), onnx "
                   "(ONNX Runtime, float), fast (refactored torch, same maths), eager (the "
                   "reference); auto: onnx-int8 when ONNX Runtime is installed, else fast")
    p.add_argument("--seconds", type=float, help="stop after this long (default: until Ctrl-C)")


def server_setup(args):
    """-> (config, stream): the config file with the flags on top, and the model."""
    import torch
    from ..server.frame_graph import load_stream
    from ..server.config import apply_overrides, load_config
    from ..model.runners import step_threads
    torch.set_num_threads(step_threads(args.threads)[0])
    cfg = apply_overrides(load_config(args.config), args)
    return cfg, load_stream(args.checkpoint, args.runner, args.threads)


def _scope(host: str) -> str:
    if host in ("127.0.0.1", "localhost", "::1"):
        return "this machine only"
    if host in ("0.0.0.0", "::", ""):
        return "every interface: reachable from your LAN"
    return f"the interface {host}"


def input_line(d: dict, spec) -> str:
    """One startup line per input: what it takes and where it listens."""
    what = spec.description or d["type"]
    if getattr(spec, "network", False):
        host, port = d.get("host", "127.0.0.1"), d.get("port")
        return f"{what} on udp {host}:{port} ({_scope(host)})"
    if "baudrate" in d and "port" in d:
        return f"{what} on {d['port']} at {d['baudrate']} baud"
    return f"{what} {({k: v for k, v in d.items() if k not in ('type', 'name')})}"


def print_endpoints(server) -> None:
    """What listens where, what goes out where, who the performers are."""
    from ..server.replay import input_spec
    host = server.cfg.host
    token = "?token=<hidden>" if server.cfg.token else ""   # logs and screens get shared
    lan = "" if host not in ("127.0.0.1", "localhost") else "; --host 0.0.0.0 for the LAN"
    print(f"WebSocket: ws://{host}:{server.port}/ws{token}   ({_scope(host)}{lan})")
    print(f"viewer:    http://{host}:{server.port}/{token}")
    for d in server.cfg.inputs:
        print(f"input {d['name']}: {input_line(d, input_spec(d['type']))}")
    if not server.cfg.inputs:
        print("input: none (add one: --input udp, --input slimevr, --input serial:port=...)")
    for d, out in server.outputs:
        where = out.describe() if hasattr(out, "describe") else d.get("type")
        print(f"output {d['name']}: performer {d.get('performer', 0)} {where}")
    for p in server.cfg.performers:
        print(f"performer {p.id} ({p.name}): {_sites(p)}")
    print("Ctrl-C to stop", flush=True)


def _sites(p) -> str:
    from ..body.joints import SENSOR_SITES
    from ..server.config import default_sites
    if p.sites == default_sites(p.id):
        extra = "" if p.id else '"<site>" or '
        return (f"default site map (devices named {extra}\"{p.id}:<site>\" on any input); "
                "SlimeVR trackers by their announced positions")
    by_site = {}
    for (inp, dev), i in p.sites.items():
        by_site.setdefault(SENSOR_SITES[i], []).append(f"{inp}:{dev}")
    missing = [s for s in SENSOR_SITES if s not in by_site]
    return ", ".join(f"{s} <- {' | '.join(v)}" for s, v in by_site.items()) + (
        f"; not mapped: {', '.join(missing)}" if missing else "")


@contextmanager
def listen_errors(cfg):
    """A server that cannot listen says why in one line (``serve`` and ``demo``): a busy
    port, a port below 1024, a host that is not this machine's."""
    import errno
    import socket
    try:
        yield
    except OSError as e:
        where = f"{cfg.host}:{cfg.port}"
        if e.errno == errno.EADDRINUSE:
            raise SystemExit(f"fip-bridge: error: port {cfg.port} ({where}) is in use, perhaps "
                             f"by another fip-bridge; stop it or pick another with --port")
        if e.errno in (errno.EACCES, errno.EPERM):
            raise SystemExit(f"fip-bridge: error: not allowed to listen on {where}; use a port "
                             f"above 1023 with --port")
        if e.errno == errno.EADDRNOTAVAIL or isinstance(e, socket.gaierror):
            raise SystemExit(f"fip-bridge: error: cannot listen on {cfg.host!r}: not an address "
                             f"of this machine; use --host 127.0.0.1 or 0.0.0.0")
        raise SystemExit(f"fip-bridge: error: cannot listen on {where}: {e.strerror or e}")


def _run(args) -> int:
    import asyncio
    import logging
    from ..outputs.protocol import Calibrate
    from ..server.app import run_server
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    logging.getLogger("websockets").setLevel(logging.WARNING)  # not a line per connection
    cfg, stream = server_setup(args)
    cmds = [Calibrate(cfg.performers[0].id)] if args.calibrate else []
    if args.assign is not None and cfg.performer(args.assign) is None:
        raise SystemExit(f"fip-bridge: error: --assign {args.assign}: no such performer")

    def started(server) -> None:
        server.config_path = args.config   # where assignments (--assign, the viewer) go
        print_endpoints(server)
        if args.assign is not None:
            server.start_assignment(args.assign, args.config)
    with listen_errors(cfg):
        asyncio.run(run_server(cfg, stream, args.seconds, getattr(args, "record", None),
                               on_started=started, commands=cmds))
    return 0


def register(sub) -> None:
    p = sub.add_parser("serve", help="the real-time server: sensor inputs -> FIP -> WebSocket, "
                       "VMC, VRChat")
    add_serve_arguments(p)
    p.add_argument("--record", metavar="FILE", help="also write a recording (.fiprec)")
    p.set_defaults(func=_run)
