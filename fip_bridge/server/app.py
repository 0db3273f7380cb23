"""The asyncio server: sensor inputs -> the engine (one model step per frame) -> WebSocket
clients (``protocol/SPEC.md``), VMC and VRChat, and a recording.

One thread: the frame is stepped inline, in the callback of the sample that completes it
(or by the driver task at the frame's deadline), then encoded once per (performer,
convention) and queued to every client, before the loop reads anything else. A hop to a
worker thread measured slower on two cores (issue 13: the wake-up and the GIL hand-back
cost more than the step blocks the loop), and inline the engine never sees two threads,
so a recording replays exactly (``offline.run_offline``). ``engine.profile`` times each
stage; with ``FIP_BRIDGE_PROFILE=FILE`` the server writes it there every second
(``bench server`` reads it).

The WebSocket endpoint (handshake policy, client messages, per-client budgets) is
``websocket.WebSocketEndpoint``; inputs and outputs are ``wiring.InputsOutputs``.
"""

from __future__ import annotations

import asyncio
import logging
import os
import signal
import time
from collections import deque
from pathlib import Path

from websockets.asyncio.server import serve

from ..outputs import protocol as proto
from ..outputs.frame_codec import FrameEncoder, finish
from ..outputs.pose import CALIBRATING, NOT_CALIBRATED
from .calibration_files import CalibrationFiles
from .clients import (SERVER_COMMAND_BURST, SERVER_COMMAND_RATE, STALL_S, Budget, Client,
                      RateLog, route_pythonosc_logs)
from .config import ServerConfig
from .engine import Engine, EngineError
from .events import Calibrated, CalibrationProgress, PerformersChanged
from .websocket import MAX_MESSAGE, WebSocketEndpoint
from .wiring import InputsOutputs, input_spec  # noqa: F401  (input_spec: importable here)

log = logging.getLogger("fip_bridge.server")
WRITE_LIMIT = 16 * 1024
WARM_LEAD_S = 0.004   # keep_warm runs this long before a frame: the loop's timers wake up to ~1.5 ms late
# keep_warm pays for one or two performers only: a one-row frame reads each weight once, so a
# cold cache costs it most (server median -29% at 1, -4% at 2); at 8 and 32 the batch's own
# work hides the misses (no gain, and a spare run that can delay a frame: docs/benchmarks.md)
WARM_MAX_PERFORMERS = 2


class Server(InputsOutputs, WebSocketEndpoint):
    """The frame loop and commands; the WebSocket endpoint is ``websocket.WebSocketEndpoint``,
    inputs and outputs are wired in ``wiring.InputsOutputs``."""

    def __init__(self, cfg: ServerConfig, stream, recording: str | Path | None = None,
                 clock=time.monotonic, calibration_dir: str | Path | None = None):
        self.cfg, self.clock = cfg, clock
        self.calibrations = CalibrationFiles(calibration_dir if calibration_dir is not None
                                             else cfg.calibration_dir)
        self.engine = Engine(cfg.performers, stream, cfg.fps, cfg.stale_after,
                             cfg.translation and cfg.translation_method,
                             self.calibrations.load(p.id for p in cfg.performers))
        self.clients: set[Client] = set()
        self.recording_path = recording
        self.recorder = None
        self.input_addrs: dict[str, tuple] = {}
        self.parsers: dict[str, list] = {}
        self.socket_stats: dict[str, dict] = {}   # per UDP input: recv_buffer, kernel_dropped
        self.outputs: list[tuple[dict, object]] = []
        self.stats = {"frames": 0, "steps": 0, "clients_total": 0, "refused": 0,
                      "bad_messages": 0, "input_errors": 0, "step_ms_max": 0.0,
                      "input_commands": 0, "bad_commands": 0, "refused_origin": 0,
                      "rate_limited": 0, "stalled": 0, "busy_commands": 0, "warm_runs": 0}
        self.step_times: deque[float] = deque(maxlen=120)   # seconds per step, the last 2 s (status)
        self.latencies: deque[int] = deque(maxlen=120)
        self._encoder = FrameEncoder()
        self._send_open = False
        warm = getattr(stream, "warm", None)   # the fused frame runner's (keep_warm)
        self._warm = warm if cfg.keep_warm and len(cfg.performers) <= WARM_MAX_PERFORMERS else None
        self._warmed: float | None = None   # the frame (``engine.next_t``) last warmed for
        self._profile_path = os.environ.get("FIP_BRIDGE_PROFILE") or None
        self._stop = asyncio.Event()
        self._kick = asyncio.Event()
        self._tasks: list[asyncio.Task] = []
        self._ws = None
        self._ratelog = RateLog()
        self._commands = Budget(SERVER_COMMAND_RATE, SERVER_COMMAND_BURST)
        self._bad_seen: dict[str, int] = {}
        self._uncalibrated_said: set[int] = set()   # performers told "not calibrated" once
        self.port: int | None = None
        self.on_frame_sent = None     # bench hook: called on the loop after a frame is written

    # -- life cycle ------------------------------------------------------------------------

    async def start(self) -> None:
        route_pythonosc_logs(self._ratelog)  # its root-logger warnings: rate-limited, ours
        if self.recording_path is not None:
            from .recording import RecordingWriter
            from .recording import engine_header
            self.recorder = RecordingWriter(self.recording_path, engine_header(self.engine, self.cfg))
        # A small write buffer: backpressure reaches the client's own queue (which drops old
        # frames) quickly, instead of stale frames piling up in the socket's buffer.
        self._ws = await serve(self._handler, self.cfg.host, self.cfg.port, max_size=MAX_MESSAGE,
                               max_queue=16, write_limit=WRITE_LIMIT, close_timeout=2.0,
                               process_request=self._process_request, compression=None)
        self.port = next(iter(self._ws.sockets)).getsockname()[1]
        for d in self.cfg.outputs:
            await self._open_output(d)
        for d in self.cfg.inputs:
            self._tasks.append(asyncio.create_task(self._run_input(d)))
        self._driver_task = asyncio.create_task(self._driver())
        self._tasks.append(asyncio.create_task(self._status_loop()))

    async def stop(self) -> None:
        self._stop.set()
        self._kick.set()
        if getattr(self, "_driver_task", None) is not None:
            try:  # let a step in flight finish, so a recording ends with its outputs
                await asyncio.wait_for(self._driver_task, 5.0)
            except (asyncio.TimeoutError, asyncio.CancelledError):
                pass
        for t in self._tasks:
            t.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        if self._ws is not None:
            self._ws.close()
            await self._ws.wait_closed()
        for _, out in self.outputs:
            out.close()
        if self.recorder is not None:
            self.recorder.close()

    async def __aenter__(self):
        await self.start()
        return self

    async def __aexit__(self, *exc):
        await self.stop()

    # -- samples (the transports: wiring.py) -----------------------------------------------

    def _on_samples(self, samples) -> None:
        t = self.clock()
        if self.recorder is not None:
            self.recorder.samples(t, samples)
        self.engine.ingest(samples, t)
        if self.engine.due(t) and not self._stop.is_set():
            self._step(self.clock(), t)  # inline: this sample completed the frame

    # -- the frame loop --------------------------------------------------------------------

    async def _driver(self) -> None:
        while not self._stop.is_set():
            now = self.clock()
            if self.engine.due(now):
                self._step(now)   # the deadline, with whatever is there
                await asyncio.sleep(0)
                continue
            until = self.engine.wakeup(now)
            warm_at = self._warm_at()
            if warm_at is not None and now >= warm_at:
                self._warmed = self.engine.next_t
                self._warm()
                self.stats["warm_runs"] += 1
                continue
            self._kick.clear()
            try:
                wake = until if warm_at is None else min(until, warm_at)
                await asyncio.wait_for(self._kick.wait(), max(0.0, wake - now))
            except asyncio.TimeoutError:
                pass

    def _warm_at(self) -> float | None:
        """When to run the model once, idle, before the next frame (``keep_warm``: a frame
        that finds the weights in the cache is ~0.35 ms faster, ``FusedFrameRunner.warm``):
        ``WARM_LEAD_S`` before the frame the pacer expects, once per frame."""
        t = self.engine.next_t
        if self._warm is None or t is None or t == self._warmed:
            return None
        return t - WARM_LEAD_S

    def _step(self, now: float, arrived: float | None = None) -> None:
        """One frame: step, encode, queue, outputs. ``arrived``: when the sample that made it
        due was taken in (the profile's hand-off stage)."""
        if self.recorder is not None:
            self.recorder.tick(now)
        poses = self.engine.step(now, 0.0 if arrived is None else now - arrived)
        self._events()
        self._say_uncalibrated(poses)
        sent = self._send_frames(poses, now)
        done = self.clock()
        self.stats["steps"] += 1
        self.step_times.append(done - now)
        self.stats["step_ms_max"] = max(self.stats["step_ms_max"], (done - now) * 1e3)
        for pose in poses:
            pose.latency_us += int((sent - now) * 1e6)
            self.latencies.append(pose.latency_us)
            if self.recorder is not None:
                self.recorder.pose(now, pose)
            self.stats["frames"] += 1
            for d, out in self.outputs:
                if int(d.get("performer", 0)) == pose.performer:
                    self._submit(d, out, pose, done)
        self._kick.set()  # the driver re-reads the next deadline

    def _say_uncalibrated(self, poses) -> None:
        """Once per performer, in the terminal: its frames stream flagged "not calibrated"
        (no saved calibration, none running), and how to calibrate."""
        for pose in poses:
            pid = pose.performer
            if (pose.flags & (NOT_CALIBRATED | CALIBRATING)) != NOT_CALIBRATED \
                    or pid in self._uncalibrated_said:
                continue
            self._uncalibrated_said.add(pid)
            log.warning("performer %d: not calibrated: its frames are flagged so and the pose is "
                        "not aligned to the body. Calibrate: stand in a T-pose and press "
                        "Calibrate in the viewer (http://%s:%s/), send {\"type\": \"calibrate\", "
                        "\"performer\": %d} on the WebSocket, or restart with --calibrate",
                        pid, self.cfg.host, self.port, pid)

    def _frame_written(self) -> None:
        if self._send_open:  # the frame's first message on a socket: the profile's "send"
            self._send_open = False
            self.engine.profile.mark("send")
        if self.on_frame_sent is not None:
            self.on_frame_sent()

    def _send_frames(self, poses, now: float) -> float:
        """Every pose's ``frame`` message, encoded once per (convention, positions) that some
        client wants, stamped with its latency when complete, into the clients' queues.
        Each group goes out as soon as it is encoded, and groups whose clients all have a
        backlog (not reading) come last, so a stalled client's encoding never delays a
        reading one's frame. -> when the first group was encoded (``latency_us``)."""
        groups: dict[tuple[str, bool], list[Client]] = {}
        for c in self.clients:
            groups.setdefault((c.convention, c.positions), []).append(c)
        first = None
        for (convention, positions), clients in sorted(
                groups.items(), key=lambda g: all(c.queue for c in g[1])):
            parts = self._encoder.encode(poses, convention, positions)
            t = self.clock()
            lat = int((t - now) * 1e6)
            msgs = [finish(head, p.latency_us + lat, tail) for p, (head, tail) in zip(poses, parts)]
            if first is None:
                first = t
                self.engine.profile.mark("encode")
                self._send_open = bool(poses)   # the first socket write marks "send"
            for pose, msg in zip(poses, msgs):  # an idle client's is written here (write-through)
                for c in clients:
                    if c.wants(pose.performer):
                        c.put(msg, frame=True)
        if first is None:
            self.engine.profile.mark("encode")
        return self.clock() if first is None else first

    def _events(self) -> None:
        events, self.engine.events = self.engine.events, []
        for ev in events:
            match ev:
                case CalibrationProgress(performer=pid, state=state, remaining_s=remaining,
                                         message=message):
                    self._broadcast(proto.encode_calibration(pid, str(state), remaining, message))
                    self._say_calibration(pid, str(state), remaining, message)  # the terminal too
                case Calibrated(performer=pid, calibration=cal):
                    self.calibrations.save(pid, cal)
                    self._broadcast_performers()
                case PerformersChanged():
                    self._broadcast_performers()

    def _broadcast(self, msg: bytes) -> None:
        for c in self.clients:
            c.put(msg)

    def _broadcast_performers(self) -> None:
        infos, by_convention = self.engine.infos(), {}
        for c in self.clients:  # encoded once per convention, not per client
            if c.convention not in by_convention:
                by_convention[c.convention] = proto.encode_performers(infos, c.convention)
            c.put(by_convention[c.convention], key="performers")

    async def _status_loop(self) -> None:
        last_steps, last_t = self.stats["steps"], self.clock()
        while not self._stop.is_set():
            await asyncio.sleep(1.0)
            now = self.clock()
            fps = (self.stats["steps"] - last_steps) / max(now - last_t, 1e-3)
            last_steps, last_t = self.stats["steps"], now
            self._report_bad_input()
            if self._profile_path is not None:
                self.engine.profile.save(self._profile_path)
            for c in [c for c in self.clients if c.stalled(self.clock()) and not c.aborted]:
                c.aborted = True
                self.stats["stalled"] += 1
                self._ratelog("stalled", "disconnecting a client that has read nothing for %g s",
                              STALL_S)
                c.ws.transport.abort()  # no close handshake: it is not reading anyway
            wanted = [c for c in self.clients if c.status]
            if not wanted:
                continue
            lat = self.latencies[-1] / 1e3 if self.latencies else 0.0
            for st in self.engine.status(now, float(fps), lat):
                msg = proto.encode_status(**st)
                for c in wanted:
                    if c.wants(st["performer"]):
                        c.put(msg, key=("status", st["performer"]))

    def _apply(self, cmd, client: Client | None) -> None:
        now = self.clock()
        if self.recorder is not None:
            self.recorder.command(now, cmd)
        try:
            self.engine.command(cmd, now)
        except EngineError as e:
            if client is not None:
                client.put(proto.encode_error(e.code, e.message, cmd.id))
            else:  # from the CLI or an input: nobody to answer, so say it in the log
                self.stats["bad_commands"] += 1
                self._ratelog("command", "%s refused: %s", type(cmd).__name__, e.message)
            return
        if client is not None:
            client.put(proto.encode_ack(cmd.id, proto.COMMAND_TYPES[type(cmd)]))
        self._events()

    def command(self, cmd) -> None:
        """Apply a protocol command from inside the process (CLI, demo, OSC)."""
        self._apply(cmd, None)


STOP_SIGNALS = ("SIGTERM", "SIGHUP")   # kill, systemd, docker stop; a closed terminal


async def run_server(cfg: ServerConfig, stream, seconds: float | None = None,
                     recording=None, on_started=None, commands=()) -> Server:
    """Serve until Ctrl-C, SIGTERM or SIGHUP (or ``seconds``); ``commands`` are applied once
    started. SIGTERM and SIGHUP stop as Ctrl-C does, the recording closed whole: their default
    would end the process with the recording's last buffered records unwritten."""
    server = Server(cfg, stream, recording)
    await server.start()
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    handled = []
    for name in STOP_SIGNALS:
        sig = getattr(signal, name, None)
        try:
            loop.add_signal_handler(sig, _stop_on, stop, name)
            handled.append(sig)
        except (TypeError, NotImplementedError, RuntimeError, ValueError):
            pass   # no such signal here (Windows), or not the main thread (tests, embedding)
    try:
        if on_started is not None:
            on_started(server)
        for c in commands:
            server.command(c)
        try:
            await asyncio.wait_for(stop.wait(), seconds)
        except asyncio.TimeoutError:
            pass
    finally:
        for sig in handled:
            loop.remove_signal_handler(sig)
        await server.stop()
    return server


def _stop_on(stop: asyncio.Event, name: str) -> None:
    log.info("%s: stopping", name)
    stop.set()
