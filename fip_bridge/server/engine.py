"""The server's core, sans-I/O: samples and commands in, one pose per performer per frame out.

Per model frame (``step(now)``), for every performer: the latest sample of each site
(``FrameAssembler``) -> the calibrator (while one runs) -> ``Calibration.apply`` -> FIP's
normalisation; then ONE batched model step for all performers (``FIPStream``, or the same
maths refactored, ``FastFIPStream``; a performer that starts, calibrates or changes body
restarts only its own row) -> local rotations of
the 24 joints in the root frame, joint 0 set to the calibrated pelvis sensor -> FK (and
gait translation) -> ``PerformerPose``. A non-finite model output never leaves: the last
good pose is held and counted.

No sockets, threads or clocks: every call takes ``now`` (seconds, the server's monotonic
clock). The same calls with the same arguments give the same poses bit for bit, which is
what lets a recording be re-run offline (``recording.run_offline``). The app must not call
``ingest``/``command`` while a ``step`` runs in its worker thread (it buffers them).

``due(now)`` / ``wakeup()`` pace the steps: a frame is stepped as soon as every streaming
site of every active performer has a new sample (so latency is not a tick's phase), held
to the model rate, or at the deadline with whatever is there.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import torch

from ..body import rotations as R
from ..body.joints import SENSOR_SITES as _SITES
from ..body.kinematics import forward_kinematics, rest_offsets
from ..body.shapes import default_table
from ..imu.normalization import normalize
from ..outputs import pose as P
from ..outputs.pose import PerformerInfo, PerformerPose
from ..outputs.protocol import Calibrate, SetMeasurements, SiteStatus, YawReset
from ..sensors.assembly import FrameAssembler
from ..sensors.calibration import Calibration, Calibrator, calibration_pose
from .config import PerformerConfig, check_measurements

ACTIVE_CAL = ("countdown", "holding")
ALL_SITES = (1 << 6) - 1


class EngineError(Exception):
    """A command the engine refuses; ``code`` is a protocol error code."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code, self.message = code, message


class Performer:
    """One performer's run-time state (the engine's row ``index`` of the batch)."""

    def __init__(self, cfg: PerformerConfig, index: int, stale_after: float,
                 calibration: Calibration | None, translation: bool, fps: float):
        self.cfg, self.index = cfg, index
        self.assembler = FrameAssembler(stale_after=stale_after)
        self.calibrator = Calibrator()
        self.calibration = calibration
        self.seq = 0
        self.active = False          # all six sites seen: its row of the model runs for real
        self.needs_reset = True      # (re)start its model row: new body, calibration or session
        self.last_good = None        # (local_q, global_q, positions) held on a bad output
        self.last_state = "none"
        self.set_measurements(cfg.measurements)
        self.translation = translation
        self.fps = fps
        self.translator = None
        self._new_translator()

    def set_measurements(self, m: dict) -> None:
        self.cfg.measurements = dict(m)
        self.meas = torch.tensor([m["sex"], m["height"], m["arm"], m["leg"]], dtype=torch.float32)
        table = default_table()
        self.rest = table.rest_joints[int(table.nearest(self.meas))].clone()  # (24, 3)
        self.needs_reset = True

    def _new_translator(self) -> None:
        if self.translation:
            from .translation import GaitTranslator
            self.translator = GaitTranslator(rest=self.rest.numpy(), fps=self.fps)

    def info(self) -> PerformerInfo:
        m = self.cfg.measurements
        return PerformerInfo(self.cfg.id, self.cfg.name, (int(m["sex"]), m["height"], m["arm"], m["leg"]),
                             self.calibration is not None, rest_offsets(self.rest).numpy())


class Engine:
    def __init__(self, performers: list[PerformerConfig], stream, fps: float = 60.0,
                 stale_after: float = 0.1, translation: bool = False,
                 calibrations: dict[int, Calibration] | None = None):
        cals = calibrations or {}
        self.stream = stream
        self.fps = float(fps)
        self.period = 1.0 / self.fps
        self.translation = bool(translation)
        # own copies: live changes (set_measurements) never reach the caller's config
        self.performers = [Performer(replace(c, measurements=dict(c.measurements)), i,
                                     stale_after, cals.get(c.id), translation, fps)
                           for i, c in enumerate(performers)]
        self.by_id = {p.cfg.id: p for p in self.performers}
        self._route: dict[tuple[str, str], tuple[Performer, int] | None] = {}
        n = len(self.performers)
        self._fresh = np.zeros(n, np.int64)        # bitmask of sites updated since the last step
        self._arrival = np.full((n, 6), -np.inf)   # for the pacer: which sites still stream
        self._seen = np.zeros(n, np.int64)         # bitmask of sites ever heard from
        self._fast_grid = False
        self._stale_after = stale_after
        self.next_t: float | None = None
        self.events: list[tuple] = []              # ("calibration", pid, state, remaining, msg),
                                                   # ("calibrated", pid, Calibration), ("performers",)
        self.stats = {"samples": 0, "unrouted": 0, "dropped": 0, "steps": 0, "nonfinite": 0}

    # -- input side (event loop) -------------------------------------------------------

    def unrouted_devices(self, limit: int = 8) -> list[str]:
        """Some ``input:device`` ids that no performer maps (for the log)."""
        return [f"{i}:{d}" for (i, d), hit in self._route.items() if hit is None][:limit]

    def forget_route(self, input_name: str, device: str) -> None:
        """A performer's sites changed for this device (zero-config assignment): route anew."""
        self._route.pop((input_name, device), None)

    def route(self, input_name: str, device: str):
        key = (input_name, device)
        if key not in self._route:
            hit = None
            for p in self.performers:
                site = p.cfg.site_of(input_name, device)
                if site is not None:
                    hit = (p, site)
                    break
            if len(self._route) < 65536:  # a flood of bogus ids cannot grow this forever
                self._route[key] = hit
            return hit
        return self._route[key]

    def performer_for(self, input_name: str, token: str) -> int | None:
        """The performer that OSC commands ``/fip/<token>/...`` on ``input_name`` address: the
        first whose sites map a sensor ``<token>/<site>`` from that input, as ``route`` would."""
        prefix = token + "/"
        for p in self.performers:
            if any(inp in (input_name, "*") and dev.startswith(prefix) for inp, dev in p.cfg.sites):
                return p.cfg.id
        return None

    def ingest(self, samples, now: float) -> None:
        for s in samples:
            self.stats["samples"] += 1
            hit = self.route(s.input, s.device)
            if hit is None:
                self.stats["unrouted"] += 1
                continue
            p, site = hit
            if p.assembler.push(site, s, now):
                self._fresh[p.index] |= 1 << site
                self._seen[p.index] |= 1 << site
                self._arrival[p.index, site] = now
            else:
                self.stats["dropped"] += 1

    def command(self, cmd, now: float) -> None:
        """Apply a ``Calibrate``, ``YawReset`` or ``SetMeasurements`` now (between steps).
        Raises ``EngineError`` for an unknown performer or a value it cannot use."""
        p = self.by_id.get(getattr(cmd, "performer", None))
        if p is None:
            raise EngineError("unknown_performer", f"no performer {getattr(cmd, 'performer', None)}")
        if isinstance(cmd, Calibrate):
            p.calibrator.start(cmd.pose, cmd.countdown_s, cmd.hold_s, now)
            self._cal_event(p)
        elif isinstance(cmd, YawReset):
            fr = p.assembler.frame(now)
            if not fr.complete:
                raise EngineError("invalid_value", f"performer {p.cfg.id}: not every site streams yet")
            base = p.calibration or Calibration()
            p.calibration = base.yaw_reset(fr.ori)
            self.events.append(("calibrated", p.cfg.id, p.calibration))
        elif isinstance(cmd, SetMeasurements):
            sex, h, a, l = cmd.measurements
            try:
                m = check_measurements({"sex": sex, "height": h, "arm": a, "leg": l})
            except ValueError as e:
                raise EngineError("invalid_value", str(e)) from None
            p.set_measurements(m)
            p._new_translator()
            self.events.append(("performers",))
        else:
            raise EngineError("unknown_type", f"not an engine command: {type(cmd).__name__}")

    def _cal_event(self, p: Performer, message: str = "") -> None:
        c = p.calibrator
        p.last_state = c.state
        self.events.append(("calibration", p.cfg.id, c.state, c.remaining_s, message or c.reason))

    # -- pacing -------------------------------------------------------------------------

    def _fast(self) -> bool:
        return self._fast_grid

    def _update_fast(self, frames) -> None:
        """Sensors well above the model rate: keep a fixed grid (latency <= one sample);
        otherwise lock the steps onto the sensors' phase."""
        rates = [fr.rate_hz for p, fr in zip(self.performers, frames) if p.active]
        self._fast_grid = bool(rates) and float(np.median(np.stack(rates), axis=1).min()) > 1.25 * self.fps

    def _all_fresh(self, now: float) -> bool:
        active = self._seen == ALL_SITES
        if not active.any():
            return False
        live = (now - self._arrival) <= self._stale_after
        need = (live * (1 << np.arange(6))).sum(-1)
        return bool(((self._fresh & need) == need)[active].all() and (need[active] > 0).all())

    def due(self, now: float) -> bool:
        if self.next_t is None:
            return self._all_fresh(now)
        if now >= self.next_t + self.period / 4:
            return True
        if self._all_fresh(now):
            return now >= self.next_t - (0.0 if self._fast() else self.period / 4)
        return False

    def wakeup(self, now: float) -> float:
        """When ``due`` may turn true without new input."""
        if self.next_t is None:
            return now + self.period
        if self._all_fresh(now):
            return self.next_t - (0.0 if self._fast() else self.period / 4)
        return self.next_t + self.period / 4

    def _advance(self, now: float) -> None:
        late = self.next_t is not None and now >= self.next_t + self.period / 4
        if self.next_t is None or (not late and not self._fast()):
            self.next_t = now + self.period            # lock onto the sensors' phase
        else:
            self.next_t += self.period                 # keep the grid
            if self.next_t < now - self.period:        # overran: resync, never burst
                self.next_t = now + self.period
        self._fresh[:] = 0

    # -- the frame (worker thread) ------------------------------------------------------

    @torch.no_grad()
    def step(self, now: float) -> list[PerformerPose]:
        self._advance(now)
        self.stats["steps"] += 1
        frames = [p.assembler.frame(now) for p in self.performers]
        self._update_fast(frames)
        for p, fr in zip(self.performers, frames):
            if fr.complete and not p.active:
                p.active, p.needs_reset = True, True
            c = p.calibrator
            if c.state in ACTIVE_CAL:
                c.push(fr.ori, fr.acc, now, fr.degraded)
                if c.state != p.last_state:
                    if c.state == "done":
                        p.calibration = c.result
                        p.needs_reset = True
                        if p.translator is not None:
                            p.translator.reset()
                        self.events.append(("calibrated", p.cfg.id, p.calibration))
                    self._cal_event(p)
        ori, acc = self._calibrated(frames)
        norm = normalize(ori, acc)
        self._reset_rows([p for p in self.performers if p.needs_reset])
        out = self.stream.step(norm.x)
        local = out["local_rotations"].clone()
        local[:, 0] = norm.root_ori
        rest = torch.stack([p.rest for p in self.performers])
        root = rest[:, 0].clone()
        if self.translation:
            for p in self.performers:
                if p.active:
                    ankle_acc = acc[p.index, 2:4].numpy()
                    pos = p.translator.step(out["joint_positions"][p.index].numpy(),
                                            norm.root_ori[p.index].numpy(), ankle_acc)
                    root[p.index] = torch.from_numpy(np.asarray(pos, np.float32))
        glob, pos = forward_kinematics(local, rest, root)
        quats = R.matrix_to_quat(torch.stack((local, glob))).numpy().astype(np.float32)
        lq, gq, pos = quats[0], quats[1], pos.numpy().astype(np.float32)
        # one check for the whole batch: finite everywhere, unit quaternions
        norm2 = (quats.astype(np.float64) ** 2).sum(-1)
        good = (np.isfinite(pos).all(axis=(1, 2)) & np.isfinite(norm2).all(axis=(0, 2))
                & (np.abs(norm2 - 1.0) < 1e-3).all(axis=(0, 2)))
        poses = []
        for p, fr in zip(self.performers, frames):
            if not p.active:
                continue
            i = p.index
            vals = (lq[i].copy(), gq[i].copy(), pos[i].copy())
            if good[i]:
                p.last_good = vals
            else:
                self.stats["nonfinite"] += 1
                vals = p.last_good or _tpose(p)
            flags = P.DEGRADED if fr.degraded else 0
            if p.calibrator.state in ACTIVE_CAL:
                flags |= P.CALIBRATING
            if p.calibration is None:
                flags |= P.NOT_CALIBRATED
            if self.translation:
                flags |= P.TRANSLATION
            t_last = fr.t_last if math.isfinite(fr.t_last) else now
            poses.append(PerformerPose(
                performer=p.cfg.id, seq=p.seq, t_us=int(round(now * 1e6)),
                local_quats=vals[0], root_position=vals[2][0].copy() if self.translation else None,
                global_quats=vals[1], world_positions=vals[2], flags=flags,
                latency_us=max(0, int(round((now - t_last) * 1e6)))))
            p.seq += 1
        return poses

    def _calibrated(self, frames) -> tuple[torch.Tensor, torch.Tensor]:
        """``Calibration.apply`` (``W R S``, ``W a - o``) for all performers at once: the
        terms are stacked once per change of any performer's calibration."""
        cals = [p.calibration or _IDENTITY for p in self.performers]
        key = tuple(map(id, cals))
        if getattr(self, "_cal_key", None) != key:
            self._cal_key = key
            self._w = torch.stack([c.world2body for c in cals]).float()
            self._s = torch.stack([c.sensor2bone for c in cals]).float()
            self._o = torch.stack([c.acc_offset for c in cals]).float()
        rot = R.quat_to_matrix(torch.from_numpy(np.stack([fr.ori for fr in frames])))
        acc = torch.from_numpy(np.stack([fr.acc for fr in frames]))
        return (self._w[:, None] @ rot @ self._s,
                (acc @ self._w.transpose(-1, -2)) - self._o)

    def _reset_rows(self, rows: list[Performer]) -> None:
        """Restart some performers' model rows (new body code, initial pose, zero LSTM
        state) and leave the others' running. Knows ``FIPStream``'s and ``FastFIPStream``'s
        layouts (every tensor's first rows performer-major); any other stream restarts all."""
        if not rows:
            return
        meas = torch.stack([p.meas for p in self.performers])
        init = torch.stack([_initial_pose(p) for p in self.performers])
        stream, b = self.stream, len(self.performers)
        idx = torch.tensor([p.index for p in rows])
        ctx = getattr(stream, "ctx", None)
        with torch.inference_mode():  # the fast runner's state tensors are inference tensors
            if isinstance(ctx, dict) and ctx["code"].shape[0] == b and hasattr(stream, "model"):
                new = stream.model.encode(meas[idx], init[idx])
                for k, v in new.items():
                    ctx[k][idx] = v
                _zero_rows([t for pair in stream.state or () for t in pair], b, idx, dim=1)
            elif isinstance(ctx, list) and ctx[1].shape[0] == b and hasattr(stream, "w"):
                from ..model.fast import context
                new, _ = context(stream.w, stream.model, meas[idx], init[idx])
                for t, v in zip(ctx, new):
                    t.view(b, -1, *t.shape[1:])[idx] = v.view(len(idx), -1, *v.shape[1:])
                _zero_rows(stream.state or [], b, idx, dim=0)
            elif _onnx_feeds(stream, b) is not None:  # ONNX Runtime: batch-first arrays
                from ..model.fast import context
                from ..model.onnx_export import pack_context
                feeds = _onnx_feeds(stream, b)
                new, _ = context(stream.w, stream.model, meas[idx], init[idx])
                sel = idx.numpy()
                feeds["context"][sel] = pack_context(new).numpy()
                for k in ("state_integral", "state_upper", "state_lower"):
                    feeds[k] = feeds[k].copy()  # ORT's outputs may be read-only
                    feeds[k][sel] = 0.0
            else:
                stream.reset(meas, init)
        for p in rows:
            p.needs_reset = False
            if p.translator is not None:
                p.translator.reset()

    # -- what clients see ---------------------------------------------------------------

    def infos(self) -> list[PerformerInfo]:
        return [p.info() for p in self.performers]

    def status(self, now: float, fps: float, latency_ms: float) -> list[dict]:
        out = []
        for p in self.performers:
            fr = p.assembler.frame(now)
            sites = [SiteStatus(s, fr.state[i], float(fr.rate_hz[i]),
                                float(np.linalg.norm(fr.acc[i])))
                     for i, s in enumerate(_SITES)]
            c = p.calibrator
            state = c.state if c.state != "none" or p.calibration is None else "done"
            out.append(dict(performer=p.cfg.id, fps=fps, latency_ms=latency_ms,
                            degraded=fr.degraded, sites=sites, calibration_state=state,
                            remaining_s=c.remaining_s))
        return out


_IDENTITY = Calibration()


def _initial_pose(p: Performer) -> torch.Tensor:
    pose = p.calibration.pose if p.calibration is not None else "tpose"
    return calibration_pose(pose).to(torch.float32)


def _onnx_feeds(stream, b: int):
    """The ONNX Runtime runner's input arrays (FastFIPStream with that backend), if any."""
    ort = getattr(stream, "_ort", None) or stream
    feeds = getattr(ort, "feeds", None)
    if isinstance(feeds, dict) and "context" in feeds and feeds["context"].shape[0] == b:
        return feeds
    return None


def _zero_rows(tensors, b: int, idx: torch.Tensor, dim: int) -> None:
    """Zero performers ``idx`` in recurrent state tensors whose ``dim`` holds ``b * k`` rows."""
    for t in tensors:
        shape = t.shape[:dim] + (b, -1) + t.shape[dim + 1:]
        v = t.view(shape)
        if dim == 0:
            v[idx] = 0.0
        else:
            v[:, idx] = 0.0


def _tpose(p: Performer):
    q = np.zeros((24, 4), np.float32)
    q[:, 0] = 1.0
    pos = forward_kinematics(torch.eye(3).expand(24, 3, 3), p.rest)[1].numpy().astype(np.float32)
    return q, q.copy(), pos
