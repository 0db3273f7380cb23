"""The Server's inputs and outputs: sensor transports in (with their OSC commands and
malformed-packet counts), the outputs out, both through their registries (no per-type code
here: ``sensors.registry`` and ``outputs.registry``).

A mixin, not a class of its own, so ``Server`` keeps one set of state: it uses the server's
``cfg``, ``clock``, ``engine``, ``stats``, ``parsers``, ``socket_stats``, ``input_addrs``,
``outputs``, ``_stop``, ``_ratelog``, ``_bad_seen``, ``_on_samples`` and ``command`` (``app.py``).
"""

from __future__ import annotations

import asyncio
import logging

from ..outputs import protocol as proto
from .replay import input_spec  # noqa: F401  (lives with the replay input: no cycle via config)

log = logging.getLogger("fip_bridge.server")
MAX_DEVICES = 4096   # devices the site assigner remembers


class InputsOutputs:
    # -- inputs ----------------------------------------------------------------------------

    async def _run_input(self, d: dict) -> None:
        """Run one transport; if it fails (a port taken, a plugin bug), log it and retry,
        so one input never stops the server."""
        spec = input_spec(d["type"])
        parsers: list = []
        self.parsers[d["name"]] = parsers
        self.socket_stats[d["name"]] = sock = {}
        conf = {**spec.defaults, **d, "clock": self.clock, "parsers": parsers,
                "socket_stats": sock,
                "on_ready": lambda addr, n=d["name"]: self.input_addrs.__setitem__(n, addr),
                "on_commands": lambda cmds, n=d["name"]: self._on_input_commands(n, cmds)}
        on_samples = self._assigning(d, parsers)
        while not self._stop.is_set():
            try:
                await spec.run(conf, on_samples, self._stop)
                return
            except asyncio.CancelledError:
                raise
            except Exception as e:
                self.stats["input_errors"] += 1
                self._ratelog(f"input:{d['name']}", "input %s failed: %s (retrying)", d["name"],
                              _why(d, e))
                await asyncio.sleep(1.0)

    def _assigning(self, d: dict, parsers: list):
        """The input's ``on_samples``: a device heard for the first time goes through the
        site assigner (``assign.py``: zero-config from announced positions, or the config line
        to paste) before the engine routes it; a device left unassigned is looked at again
        once a second, in case its position is announced later."""
        from .assign import SiteAssigner
        if getattr(self, "assigner", None) is None:
            self.assigner = SiteAssigner(self.cfg.performers)
        pid, recheck = int(d.get("performer", 0)), {}

        def on_samples(samples) -> None:
            decided = self.assigner.decided
            for s in samples:
                key = (s.input, s.device)
                state = decided.get(key)
                if state is None and len(decided) >= MAX_DEVICES:
                    continue   # a flood of bogus ids: the engine counts them unrouted
                if state is None or (state == "" and self.clock() >= recheck.get(key, 0.0)):
                    recheck[key] = self.clock() + 1.0
                    announced, part = _announced(parsers, s.device)
                    line, changed = self.assigner.see(s.input, s.device, announced, pid, part)
                    if changed:
                        self.engine.forget_route(s.input, s.device)
                    if line:
                        (log.info if changed else log.warning)("%s", line)
            if getattr(self, "_assign_req", None) is not None:
                self._assign_step(samples)
            self._on_samples(samples)
        return on_samples

    # -- interactive site assignment (assign.AssignSession) ---------------------------------

    def start_assignment(self, pid: int, path: str | None, listen_s: float = 2.0,
                         client=None) -> None:
        """Ask for each of performer ``pid``'s sites that no sensor streams to, after
        ``listen_s`` of listening (zero-config placement first); write the result to ``path``
        (None: a new performers.toml). ``client``: a WebSocket client that asked (the
        viewer), which gets every step as an ``assign`` message."""
        if self.cfg.performer(pid) is None:
            raise ValueError(f"--assign: no performer {pid}")
        self._assign_req = (pid, path, self.clock() + listen_s)
        self._session = None
        self._assign_client = client
        log.info("performer %d: assigning sites%s: have every sensor switched on and still",
                 pid, f" in {listen_s:.0f} s" if listen_s else "")

    def _assign_request(self, client, cmd) -> None:
        """The WebSocket ``assign`` command (the viewer's "Assign sensors")."""
        if self.cfg.performer(cmd.performer) is None:
            client.put(proto.encode_error("unknown_performer", f"no performer {cmd.performer}",
                                          cmd.id))
        elif getattr(self, "_assign_req", None) is not None:
            client.put(proto.encode_error("invalid_value", "an assignment is already running",
                                          cmd.id))
        else:
            self.start_assignment(cmd.performer, getattr(self, "config_path", None), 0.0, client)
            client.put(proto.encode_ack(cmd.id, "assign"))

    def _assign_say(self, pid: int, state: str, text: str, site: str = "", device: str = "") -> None:
        log.info("%s", text)
        c = getattr(self, "_assign_client", None)
        if c is not None and c in self.clients:
            c.put(proto.encode_assign(pid, state, site, device, text))

    def _assign_step(self, samples) -> None:
        from .assign import AssignSession
        pid, path, at = self._assign_req
        now = self.clock()
        if self._session is None:
            if now < at:
                return
            st = next(x for x in self.engine.status(now, 0.0, 0.0) if x["performer"] == pid)
            missing = [s.site for s in st["sites"] if s.state == "missing"]
            if not missing:
                self._assign_req = None
                self._assign_say(pid, "done", f"performer {pid}: every site has a sensor; "
                                 "nothing to assign")
                return
            self._session = AssignSession(pid, missing, now)
        sess, events = self._session, []
        for s in samples:
            if self.assigner.decided.get((s.input, s.device)) == "":
                events += sess.push(s.input, s.device, s.quat, now)
        events += sess.poll(now)
        for e in events:
            self._assign_say(pid, e.state, e.text, e.site, e.device)
        for site, key in sess.results.items():
            if self.assigner.decided.get(key) == "":
                self.assigner.place(pid, key, site)
                self.engine.forget_route(*key)
        if sess.finished:
            self._assign_req = None
            ok, text = self._write_sites(pid, path)
            self._assign_say(pid, "done" if ok else "failed", text)

    def _write_sites(self, pid: int, path: str | None) -> tuple[bool, str]:
        """Write the performer's sites into the config; -> (written, the line to show)."""
        from pathlib import Path
        import tomllib

        from .assign import site_line, with_sites
        from .config import ConfigError, from_dict
        p = self.cfg.performer(pid)
        entries = self.assigner.entries(pid)
        target = Path(path) if path else Path("performers.toml")
        pasted = "; ".join(site_line(*k, v) for k, v in entries.items())
        if not path and target.exists():
            return False, (f"performer {pid}: not written (performers.toml exists; pass "
                           f"--config performers.toml to update it); the lines: {pasted}")
        try:
            text = target.read_text() if target.exists() else ""
            new = with_sites(text, pid, {f"{i}:{d}": s for (i, d), s in entries.items()},
                             p.name, p.measurements)
            from_dict(tomllib.loads(new))   # never write a file the server would refuse
            target.write_text(new)
            return True, f"performer {pid}: sites written to {target} ({pasted})"
        except (OSError, ValueError, tomllib.TOMLDecodeError, ConfigError) as e:
            return False, f"performer {pid}: could not write {target} ({e}); the lines: {pasted}"

    def _on_input_commands(self, input_name: str, commands) -> None:
        """Commands from an input (OSC ``/fip/<performer>/calibrate``, ``.../yaw_reset``): the
        performer token mapped as that input's sensors are, the values checked against the
        protocol's, then the WebSocket commands' path; a bad one is counted, logged, dropped."""
        for c in commands:
            cmd, why = self._input_command(input_name, c)
            if cmd is None:
                self.stats["bad_commands"] += 1
                self._ratelog(f"command:{input_name}", "input %s: %s %s dropped: %s",
                              input_name, c.performer, c.kind, why)
            else:
                self.stats["input_commands"] += 1
                self.command(cmd)

    def _input_command(self, input_name: str, c):
        pid = self.engine.performer_for(input_name, c.performer)
        if pid is None:
            return None, f"no performer maps sensors {c.performer}/<site> from this input"
        if c.kind == "yaw_reset":
            return proto.YawReset(pid), ""
        if c.kind != "calibrate":
            return None, "unknown command"
        if c.pose not in proto.CALIBRATION_POSES:
            return None, f"pose must be one of {', '.join(proto.CALIBRATION_POSES)}"
        times = {k: v for k, v in (("countdown_s", c.countdown_s), ("hold_s", c.hold_s))
                 if v is not None}
        for k, v in times.items():
            lo, hi = proto.CALIBRATION_TIME_RANGE[k]
            if not lo <= v <= hi:
                return None, f"{k} must be in [{lo}, {hi}]"
        return proto.Calibrate(pid, c.pose, **times), ""

    # -- outputs ---------------------------------------------------------------------------

    def _submit(self, d: dict, out, pose, t: float) -> None:
        try:
            out.submit(pose, self._info(pose.performer), t)
        except (OSError, ValueError) as e:
            self._ratelog(f"output:{d['name']}", "output %s: %s", d["name"], e)

    def _info(self, pid: int):
        """The performer's ``PerformerInfo``, rebuilt only when its body or calibration
        changed (it runs forward kinematics)."""
        p = self.engine.by_id[pid]
        key = (id(p.rest), p.calibration is not None, p.cfg.name)
        cache = self.__dict__.setdefault("_infos", {})
        hit = cache.get(pid)
        if hit is None or hit[0] != key:
            hit = cache[pid] = (key, p.info())
        return hit[1]

    async def _open_output(self, d: dict) -> None:
        from ..outputs.registry import check_output, get_output
        t0 = self.__dict__.setdefault("_t0", self.clock())  # VMC time counts from here
        out = await get_output(d["type"]).open(check_output(d), t0)  # defaults for code-made configs
        self.outputs.append((d, out))

    def _say_calibration(self, pid: int, state: str, remaining: float, message: str) -> None:
        """Calibration in the terminal as on the socket: each state once, a failure with
        what to do."""
        last = self.__dict__.setdefault("_cal_said", {})
        if last.get(pid) == (state, message):
            return
        last[pid] = (state, message)
        where = self.calibrations.path(pid) if hasattr(self, "calibrations") else None
        if state == "countdown":
            log.info("performer %d: calibration: get into the T-pose (or N-pose); hold still "
                     "from %.1f s from now", pid, remaining)
        elif state == "holding":
            log.info("performer %d: calibration: holding, keep still for %.1f s", pid, remaining)
        elif state == "done":
            log.info("performer %d: calibrated%s", pid,
                     f" (saved to {where})" if where is not None else "")
        elif state == "failed":
            log.warning("performer %d: calibration failed: %s. Check that all six sensors stream "
                        "(the viewer's site list), stand still in the pose and calibrate again "
                        "(the viewer's Calibrate button, or restart with --calibrate)",
                        pid, message or "no reason given")

    def _report_bad_input(self) -> None:
        """Malformed packets, samples from unmapped sensors and datagrams the kernel dropped
        are counted where they are dropped; say so in the log, at most every few seconds per
        input."""
        for name, parsers in self.parsers.items():
            bad = sum(p.stats.get("malformed", 0) for p in parsers)
            if bad > self._bad_seen.get(name, 0):
                self._bad_seen[name] = bad
                self._ratelog(f"malformed:{name}", "input %s: %d malformed packets so far (dropped)",
                              name, bad)
        for name, sock in self.socket_stats.items():
            if sock.get("recv_buffer_capped") and f"capped:{name}" not in self._bad_seen:
                self._bad_seen[f"capped:{name}"] = 1
                log.info("input %s: the kernel granted a %d KiB receive buffer, less than "
                         "recv_buffer asks (its cap; Linux: sudo sysctl -w "
                         "net.core.rmem_max=%d lifts it)", name, sock["recv_buffer"] >> 10,
                         sock["recv_buffer_asked"])
            lost = sock.get("kernel_dropped") or 0
            if lost > self._bad_seen.get(f"kernel:{name}", 0):
                self._bad_seen[f"kernel:{name}"] = lost
                self._ratelog(f"kernel:{name}", "input %s: the kernel dropped %d datagrams so far: "
                              "the server fell behind its sensors (receive buffer %d KiB; "
                              "net.core.rmem_max caps it)", name, lost,
                              sock.get("recv_buffer", 0) >> 10)
        unrouted = self.engine.stats["unrouted"]
        if unrouted > self._bad_seen.get("", 0):
            self._bad_seen[""] = unrouted
            ids = self.engine.unrouted_devices()
            self._ratelog("unrouted", "%d samples from sensors no performer maps (e.g. %s): add "
                          "them to a performer's sites", unrouted, ", ".join(ids))


def _why(d: dict, e: Exception) -> str:
    """An input's failure in words that say what to do."""
    import errno
    if isinstance(e, OSError) and e.errno == errno.EADDRINUSE:
        return (f"UDP port {d.get('port')} is in use (SlimeVR-Server, another fip-bridge?); "
                f"close that program or give this input another port=")
    if isinstance(e, OSError) and e.errno == errno.EADDRNOTAVAIL:
        return f"{d.get('host')} is not an address of this machine; use host=0.0.0.0"
    return str(e) or type(e).__name__


def _announced(parsers: list, device: str) -> tuple[str | None, str]:
    """(the FIP site an input's parser says ``device`` is at, the body part it announced)."""
    for p in parsers:
        site = getattr(p, "announced", {}).get(device)
        if site is not None:
            return site, site
    for p in parsers:
        positions, mac = getattr(p, "positions", None), getattr(p, "mac", None)
        if positions and mac and device.startswith(mac + ":"):
            part = positions.get(int(device.rpartition(":")[2]), "")
            return None, "" if part == "none" else part.replace("_", " ")
    return None, ""
