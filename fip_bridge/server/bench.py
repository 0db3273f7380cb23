"""``fip-bridge bench server``: the live server's latency and capacity, over real sockets.

A real server process (``fip-bridge serve``) with N performers on one UDP input; this
process sends every performer's six sensors (one project UDP packet per performer per
frame) at 60 Hz and reads the frames back over the WebSocket. Per frame:

- end-to-end latency: the last UDP packet of a frame sent -> its WebSocket frame received
  by the client (an upper bound of "arrived -> written": it adds the loopback hops and this
  client's decode); both processes read the same CLOCK_MONOTONIC;
- server latency: the frame's ``latency_us`` (last sample arrived -> message encoded);
- per stage (``server.profile.STAGES``: hand-off, assemble, calibration, normalisation,
  model, translation, FK, poses, encode): the server's own timings of the same frames
  (``FIP_BRIDGE_PROFILE``), median and p99, so a change is measured where it lands.

Then the most performers sustained: N = 1, 16, 32, 48, 64, ... until the frames per second
per performer fall below 95 % of 60 (57) or the server falls behind its sensors (the kernel
dropped over 1 % of the datagrams: frames still go out at 60 Hz, from stale samples). Prints
the machine, the load and the model used.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ..sensors.transports import kernel_drops

FPS = 60.0


def add_arguments(p) -> None:
    from ..model.runners import RUNNERS, threads_arg
    p.add_argument("--checkpoint", default="default",
                   help="PATH or 'default' (random weights of the same architecture if the "
                   "default model is not installed: the speed is the same)")
    p.add_argument("--seconds", type=float, default=4.0, help="per measurement")
    p.add_argument("--performers", type=int, nargs="+", default=[1, 32, 64],
                   help="performer counts for the latency table")
    p.add_argument("--max-performers", type=int, default=128, help="capacity search limit")
    p.add_argument("--threads", type=threads_arg, default="auto", help="the model step's threads "
                   "(ONNX Runtime and torch); auto: 1, and 2 from 16 performers on")
    p.add_argument("--runner", choices=RUNNERS, default="auto",
                   help="the server's model step (see fip-bridge serve --help)")
    p.add_argument("--stalled-client", action="store_true",
                   help="also measure each row with a second client that never reads (tiny "
                   "receive window, positions subscribed): how far it moves the first's p99")
    p.add_argument("--stalled-rounds", type=int, default=1, metavar="N",
                   help="with --stalled-client: N pairs per row, each run right after its own "
                   "baseline; the deltas reported are the median over the pairs (default 1)")
    p.add_argument("--keep-warm-ab", type=int, default=0, metavar="ROUNDS",
                   help="also measure the first --performers count ROUNDS times each with the "
                   "server's keep_warm on and off, alternating: what it buys on this machine")
    p.add_argument("--recv-buffer", type=int, metavar="BYTES",
                   help="the UDP input's recv_buffer (default: the input's own, 1 MiB); each "
                   "row reports the datagrams the kernel dropped")
    p.add_argument("--translation", choices=("gait", "contact"), default=None,
                   help="run the server with root translation (its stage's time in the table)")
    p.add_argument("--json", action="store_true")


def _free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _checkpoint(arg: str, tmp: Path) -> tuple[str, str]:
    from ..model import resolve_checkpoint
    try:
        return str(resolve_checkpoint(arg)), arg
    except FileNotFoundError:
        if arg != "default":
            raise
        import torch
        from ..model import FIP, save_checkpoint
        torch.manual_seed(0)
        path = tmp / "random.pt"
        save_checkpoint(path, FIP().eval(), {"note": "bench: random weights"})
        return str(path), "random weights (the default model is not installed)"


def _config(n: int, ws_port: int, udp_port: int, path: Path, keep_warm: bool = True,
            recv_buffer: int | None = None, translation: str | None = None) -> None:
    lines = ["[server]", 'host = "127.0.0.1"', f"port = {ws_port}", 'calibration_dir = ""',
             f"keep_warm = {str(keep_warm).lower()}"]
    lines += ["translation = true", f'translation_method = "{translation}"'] if translation else []
    lines += ["",
             "[[input]]", 'type = "udp"', 'name = "udp"', f"port = {udp_port}"]
    lines += [f"recv_buffer = {recv_buffer}", ""] if recv_buffer else [""]
    for i in range(n):
        lines += ["[[performer]]", f"id = {i}", f'name = "bench {i}"', ""]
    path.write_text("\n".join(lines))


def _stalled_client(port: int) -> socket.socket:
    """A WebSocket client that subscribes to frames with positions and never reads: a 2 KiB
    receive window, so the server's send to it backs up within a few frames."""
    import base64
    import os as _os
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
    s.connect(("127.0.0.1", port))
    key = base64.b64encode(_os.urandom(16)).decode()
    s.sendall((f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
               f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
               "Sec-WebSocket-Version: 13\r\n\r\n").encode())
    import msgpack
    body = msgpack.packb({"type": "subscribe", "id": 1, "positions": True})
    mask = _os.urandom(4)
    s.sendall(bytes([0x82, 0x80 | len(body)]) + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(body)))
    return s


async def _measure(n: int, ckpt: str, seconds: float, threads: int | str, tmp: Path,
                   runner: str = "auto", stalled: bool = False, keep_warm: bool = True,
                   recv_buffer: int | None = None, translation: str | None = None) -> dict:
    from websockets.asyncio.client import connect
    import msgpack
    ws_port, udp_port = _free_port(), _free_port(socket.SOCK_DGRAM)
    cfg = tmp / f"bench{n}.toml"
    _config(n, ws_port, udp_port, cfg, keep_warm, recv_buffer, translation)
    profile = tmp / f"profile{n}.npz"
    env = dict(os.environ, FIP_BRIDGE_PROFILE=str(profile))
    proc = subprocess.Popen([sys.executable, "-m", "fip_bridge.cli", "serve", "--config", str(cfg),
                             "--checkpoint", ckpt, "--threads", str(threads), "--runner", runner],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    try:
        ws = None
        end = time.monotonic() + 90
        while ws is None:
            if proc.poll() is not None:
                raise RuntimeError(f"server exited: {proc.stderr.read().decode()[-2000:]}")
            try:
                ws = await connect(f"ws://127.0.0.1:{ws_port}/ws", max_size=1 << 22,
                                   compression=None)
            except OSError:
                if time.monotonic() > end:
                    raise RuntimeError("server did not start") from None
                await asyncio.sleep(0.2)
        await ws.recv()  # hello
        stall = _stalled_client(ws_port) if stalled else None
        got: list[tuple[float, int, int, int]] = []  # (received, performer, t_us, latency_us)
        stop = asyncio.Event()

        async def reader():
            async for m in ws:
                t = time.monotonic()
                msg = msgpack.unpackb(m)
                if msg.get("type") == "frame":
                    got.append((t, msg["performer"], msg["t_us"], msg["latency_us"]))
                if stop.is_set():
                    break

        task = asyncio.create_task(reader())
        warm = 1.0
        # the sensors are their own process, so this reader never delays a send
        sender = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "fip_bridge.server.bench", "--send", str(udp_port), str(n),
            str(seconds + warm), stdout=asyncio.subprocess.PIPE)
        out, _ = await sender.communicate()
        t0, sends = json.loads(out)
        await asyncio.sleep(0.3)
        t_end = sends[-1] if sends else t0
        wait = time.monotonic() + 3.0   # the server writes its profile once a second
        while time.monotonic() < wait and not _profile_covers(profile, t_end):
            await asyncio.sleep(0.1)
        stop.set()
        await ws.close()
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        if stall is not None:
            stall.close()
        dropped = kernel_drops(port=udp_port)   # the server's socket, while it still exists
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
    t_start = t0 + warm
    t_end = sends[-1] if sends else t_start
    window = [g for g in got if t_start <= g[2] / 1e6 <= t_end]
    send_arr = np.asarray(sends)
    e2e, server = [], []
    for recv, _, t_us, lat in window:
        k = np.searchsorted(send_arr, t_us / 1e6, side="right") - 1  # latest frame sent before the step
        if k >= 0:
            e2e.append(recv - send_arr[k])
            server.append(lat / 1e6)
    dur = max(t_end - t_start, 1e-6)
    fps = len(window) / n / dur
    ms = lambda a, q: round(float(np.percentile(a, q)) * 1e3, 3) if len(a) else None
    return {"performers": n, "stalled_client": stalled, "fps_per_performer": round(fps, 2), "frames": len(window),
            "datagrams_sent": n * len(sends), "kernel_dropped": dropped,
            "e2e_ms_median": ms(e2e, 50), "e2e_ms_p99": ms(e2e, 99),
            "server_ms_median": ms(server, 50), "server_ms_p99": ms(server, 99),
            "stages": _stages(profile, t_start, t_end)}


def _profile_covers(path: Path, t_end: float) -> bool:
    try:
        with np.load(path) as z:
            return len(z["t"]) > 0 and float(z["t"][-1]) >= t_end - 0.05
    except (OSError, ValueError, KeyError):
        return False


def _stages(path: Path, t_start: float, t_end: float) -> dict | None:
    """The server's per-stage times (ms) of the frames stepped in the window."""
    from .profile import StageTimes
    try:
        with np.load(path) as z:
            t, rows = z["t"], z["ms"]
    except (OSError, ValueError, KeyError):
        return None
    return StageTimes.summary(rows[(t >= t_start) & (t <= t_end)])


def send(port: int, n: int, seconds: float) -> tuple[float, list[float]]:
    """The sensors: every performer's packet each 1/60 s (absolute schedule, a short sleep
    then a spin, so frames leave on time); -> (start, send time of each frame's last packet)."""
    from ..sensors.wire.fipudp import encode_packet
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sends = []
    t0 = time.monotonic() + 0.05
    for k in range(int(seconds * FPS)):
        due = t0 + k / FPS
        while (left := due - time.monotonic()) > 0:
            time.sleep(left - 0.001 if left > 0.002 else 0)
        t_us = int(time.monotonic() * 1e6)
        packets = []
        for p in range(n):
            a = 0.05 * math.sin(k / 20 + p)
            q = (math.sqrt(1 - a * a), a, 0.0, 0.0)
            sensors = [(i, q, (0.1 * math.sin(k / 9), 0.0, 0.0), t_us) for i in range(6)]
            packets.append(encode_packet(k, p, sensors))
        for data in packets[:-1]:
            sock.sendto(data, ("127.0.0.1", port))
        sends.append(time.monotonic())  # just before the last packet leaves: never after it lands
        sock.sendto(packets[-1], ("127.0.0.1", port))
    return t0, sends


def run(args) -> int:
    from ..model.bench import machine as machine_info  # here: the --send subprocess stays torch-free
    machine = machine_info()
    machine.pop("torch_threads", None)  # this client's, not the server's (that is --threads)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        ckpt, model = _checkpoint(args.checkpoint, tmp)
        table, stalls = [], []
        for n in args.performers:
            row = asyncio.run(_measure(n, ckpt, args.seconds, args.threads, tmp, args.runner,
                                     recv_buffer=args.recv_buffer,
                                     translation=getattr(args, "translation", None)))
            table.append(row)
            if not args.json:
                print(_row(row), flush=True)
                print(_stage_row(row), flush=True)
            if args.stalled_client:   # right after its baseline: the machine drifts in minutes
                stalls.append(_stalled_pairs(args, ckpt, tmp, row))
        ab = _keep_warm_ab(args, ckpt, tmp) if args.keep_warm_ab > 0 else None
        sustained, tried = 0, []
        n = 16
        while n <= args.max_performers:
            r = next((t for t in table if t["performers"] == n), None)
            if r is None:
                r = asyncio.run(_measure(n, ckpt, args.seconds, args.threads, tmp, args.runner,
                                     recv_buffer=args.recv_buffer,
                                     translation=getattr(args, "translation", None)))
                if not args.json:
                    print(_row(r), flush=True)
            tried.append(r)
            if not sustained_row(r):
                break
            sustained = n
            n += 16
    out = {"machine": machine, "model": model, "threads": args.threads, "runner": args.runner,
           "latency": table, "stalled_client": stalls, "keep_warm_ab": ab,
           "capacity": tried, "max_performers_at_60hz": sustained,
           "targets": {"server_ms_median_1_performer": 1.0, "server_ms_p99_1_performer": 2.0,
                       "e2e_minus_server_ms_1_performer": 0.3, "server_ms_p99_32_performers": 6.0,
                       "performers_at_60hz": 64, "stalled_client_p99_delta_ms": 0.5}}
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        load = f", load {machine['load_average_1m']:.2f}" if "load_average_1m" in machine else ""
        print(f"machine: {machine['cpu']}, {machine['cores']} cores{load}; "
              f"model: {model}; runner {args.runner}; threads {args.threads}")
        print(f"most performers sustained at 60 Hz: {sustained} (searched in steps of 16)")
    return 0


def sustained_row(r: dict) -> bool:
    """Did the server keep up: frames at 95 % of the rate, and no more than 1 % of the
    sensors' datagrams lost in the kernel (a server that cannot read its input still steps
    at 60 Hz, on stale samples)."""
    lost = (r.get("kernel_dropped") or 0) / max(r.get("datagrams_sent") or 1, 1)
    return r["fps_per_performer"] >= 0.95 * FPS and lost <= 0.01


def _keep_warm_ab(args, ckpt: str, tmp: Path) -> dict:
    """keep_warm on and off, alternating (the machine drifts more than one change moves the
    median): each run's server median, and the ratio of their medians."""
    n = args.performers[0]
    runs, p99, model = ({"on": [], "off": []} for _ in range(3))
    for _ in range(args.keep_warm_ab):
        for key in runs:
            r = asyncio.run(_measure(n, ckpt, args.seconds, args.threads, tmp, args.runner,
                                     keep_warm=key == "on", recv_buffer=args.recv_buffer))
            runs[key].append(r["server_ms_median"])
            p99[key].append(r["server_ms_p99"])
            model[key].append((r.get("stages") or {}).get("model", {}).get("median_ms"))
            if not args.json:
                print(f"keep_warm {key:3s}: {_row(r)}", flush=True)
    on, off = float(np.median(runs["on"])), float(np.median(runs["off"]))
    return {"performers": n, "server_ms_median_on": runs["on"], "server_ms_median_off": runs["off"],
            "server_ms_p99_on": p99["on"], "server_ms_p99_off": p99["off"],
            "model_ms_median_on": model["on"], "model_ms_median_off": model["off"],
            "ratio_on_to_off": round(on / off, 3)}


def _stalled_pairs(args, ckpt: str, tmp: Path, row: dict) -> dict:
    """``row``'s count with a client that never reads, ``--stalled-rounds`` times, each run
    paired with the baseline just before it (``row`` for the first): the median deltas."""
    n, pairs, first = row["performers"], [], None
    for k in range(max(1, args.stalled_rounds)):
        base = row if k == 0 else asyncio.run(_measure(n, ckpt, args.seconds, args.threads, tmp,
                                                       args.runner, recv_buffer=args.recv_buffer))
        r = asyncio.run(_measure(n, ckpt, args.seconds, args.threads, tmp, args.runner, stalled=True,
                                 recv_buffer=args.recv_buffer))
        first = first or r
        pairs.append({"server_p99_delta_ms": _delta(r, base, "server_ms_p99"),
                      "e2e_p99_delta_ms": _delta(r, base, "e2e_ms_p99")})
    med = lambda key: (None if any(p[key] is None for p in pairs)
                       else round(float(np.median([p[key] for p in pairs])), 3))
    d = {"performers": n, "with": first, "pairs": pairs,
         "server_p99_delta_ms": med("server_p99_delta_ms"), "e2e_p99_delta_ms": med("e2e_p99_delta_ms")}
    if not args.json:
        print(f"{n:4d} performers, one client never reading: {_row(first)[18:]}; p99 moved by "
              f"{d['e2e_p99_delta_ms']} ms (e2e), {d['server_p99_delta_ms']} ms (server)"
              f"{f', median of {len(pairs)} pairs' if len(pairs) > 1 else ''}", flush=True)
    return d


def _delta(a: dict, b: dict, key: str):
    return None if a[key] is None or b[key] is None else round(a[key] - b[key], 3)


def _stage_row(r: dict) -> str:
    st = r.get("stages") or {}
    parts = [f"{k} {v['median_ms']:.3f}/{v['p99_ms']:.3f}" for k, v in st.items() if isinstance(v, dict)]
    return "      per stage, median/p99 ms: " + (", ".join(parts) if parts else "not reported")


def _row(r: dict) -> str:
    return (f"{r['performers']:4d} performers: {r['fps_per_performer']:6.2f} fps each; "
            f"end-to-end median {r['e2e_ms_median']} ms, p99 {r['e2e_ms_p99']} ms; "
            f"server (arrived -> encoded) median {r['server_ms_median']} ms, p99 {r['server_ms_p99']} ms"
            + (f"; the kernel dropped {r['kernel_dropped']} of {r['datagrams_sent']} datagrams"
               if r.get("kernel_dropped") else ""))


if __name__ == "__main__":
    import argparse
    if sys.argv[1:2] == ["--send"]:
        print(json.dumps(send(int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4]))))
        raise SystemExit(0)
    ap = argparse.ArgumentParser(prog="fip-bridge bench server")
    add_arguments(ap)
    raise SystemExit(run(ap.parse_args()))
