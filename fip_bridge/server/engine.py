"""The server's core, sans-I/O: samples and commands in, one pose per performer per frame out.

``step(now)`` runs the stages of ``profile.STAGES`` over the whole batch of performers, each
one numpy operation for all of them (no per-joint or per-site Python):

- assemble: every performer's latest samples (``FrameAssembler`` rows in one shared array),
  site states, degraded and complete flags;
- calibration: the calibrators while one runs, then ``Calibration.apply`` (``W R S``,
  ``W a - o``) stacked for everyone;
- normalisation: FIP's root-relative inputs;
- model: ``reset_rows`` for performers that start, calibrate or change body (the only
  thing the engine asks of a runner besides ``reset``/``step``), then ONE batched step;
- translation (optional), then FK: world rotations ``R_root G``, joint positions by one
  matmul down the chains, quaternions, one finite/unit check for the batch (a bad output
  never leaves: the last good pose is held and counted);
- poses: one ``PerformerPose`` per active performer, views into the batch's arrays.

With a runner that has ``step_frame`` (``frame_graph.FusedFrameRunner``, what the ``onnx``
and ``onnx-int8`` runners are in the server) calibration, normalisation, the model and FK
are one graph call from the raw samples to the quaternions: those stages' times are then
inside "model", and only translation (it needs the model's joints) and adding the root run
around it. The other runners get the same maths in numpy (``frame_numpy``).

No sockets or threads; every call takes ``now`` (seconds, the server's monotonic clock), and
the same calls with the same arguments give the same poses bit for bit, which is what lets
a recording be re-run offline (``offline.run_offline``). Stage wall times go to
``self.profile`` only. ``due(now)`` / ``wakeup()`` pace the steps (``pacing.Pacer``).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import torch

from ..body.joints import NUM_JOINTS
from ..body.joints import SENSOR_SITES as _SITES
from ..body.kinematics import joint_positions_np, rest_offsets
from ..body.shapes import default_table
from ..motion.translation import TRANSLATORS
from ..outputs import pose as P
from ..outputs.pose import PerformerInfo, PerformerPose
from ..outputs.protocol import Calibrate, SetMeasurements, SiteStatus, YawReset
from ..sensors.assembly import FrameAssembler, SiteRows
from ..sensors.calibration import Calibration, CalibrationState, Calibrator, calibration_pose
from .config import PerformerConfig, check_measurements
from . import frame_numpy as F
from .events import Calibrated, CalibrationProgress, EngineEvent, PerformersChanged
from .pacing import Pacer
from .profile import StageTimes



class EngineError(Exception):
    """A command the engine refuses; ``code`` is a protocol error code."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code, self.message = code, message


class Performer:
    """One performer's run-time state (the engine's row ``index`` of the batch)."""

    def __init__(self, cfg: PerformerConfig, index: int, rows: SiteRows, offsets: np.ndarray,
                 stale_after: float, calibration: Calibration | None, translation: str | None,
                 fps: float):
        self.cfg, self.index = cfg, index
        self.assembler = FrameAssembler(stale_after=stale_after, rows=rows)
        self.calibrator = Calibrator()
        self.calibration = calibration
        self.seq = 0
        self.active = False          # all six sites seen: its row of the model runs for real
        self.needs_reset = True      # (re)start its model row: new body, calibration or session
        self.last_good = None        # (local_q, global_q, positions) held on a bad output
        self.last_state = CalibrationState.NONE
        self.translation, self.fps = translation, fps
        self.translator = None
        self.offsets = offsets       # (24, 3) bone offsets: a row of the engine's batch array
        self.set_measurements(cfg.measurements)

    def set_measurements(self, m: dict) -> None:
        self.cfg.measurements = dict(m)
        self.meas = torch.tensor([m["sex"], m["height"], m["arm"], m["leg"]], dtype=torch.float32)
        table = default_table()
        self.rest = table.rest_joints[int(table.nearest(self.meas))].clone()  # (24, 3)
        self.offsets[:] = rest_offsets(self.rest).numpy()
        self.needs_reset = True
        if self.translation:
            self.translator = TRANSLATORS[self.translation](rest=self.rest.numpy(), fps=self.fps)

    def initial_pose(self) -> torch.Tensor:
        pose = self.calibration.pose if self.calibration is not None else "tpose"
        return calibration_pose(pose).to(torch.float32)

    def info(self) -> PerformerInfo:
        m = self.cfg.measurements
        return PerformerInfo(self.cfg.id, self.cfg.name, (int(m["sex"]), m["height"], m["arm"], m["leg"]),
                             self.calibration is not None, self.offsets.copy())


class Engine:
    def __init__(self, performers: list[PerformerConfig], stream, fps: float = 60.0,
                 stale_after: float = 0.1, translation: bool | str = False,
                 calibrations: dict[int, Calibration] | None = None):
        """``translation``: False (off), True or "gait" (the gait step: what recordings made
        before the method choice mean by true), "contact" (``motion.translation``)."""
        cals = calibrations or {}
        self.stream = stream
        self._fused = hasattr(stream, "step_frame")   # a runner of the whole frame graph
        self.fps = float(fps)
        self.period = 1.0 / self.fps
        method = "gait" if translation is True else translation or None
        if method is not None and method not in TRANSLATORS:
            raise ValueError(f"translation must be one of {sorted(TRANSLATORS)}, got {translation!r}")
        self.translation, self.translation_method = method is not None, method
        n = len(performers)
        self.rows = SiteRows.batch(n)
        self.offsets = np.zeros((n, NUM_JOINTS, 3), np.float32)
        # own copies: live changes (set_measurements) never reach the caller's config
        self.performers = [Performer(replace(c, measurements=dict(c.measurements)), i, self.rows[i],
                                     self.offsets[i], stale_after, cals.get(c.id), method, fps)
                           for i, c in enumerate(performers)]
        self.by_id = {p.cfg.id: p for p in self.performers}
        self._route: dict[tuple[str, str], tuple[Performer, int] | None] = {}
        self.pacer = Pacer(n, self.fps, stale_after)
        self._active = np.zeros(n, bool)
        self._stale_after = stale_after
        self._started = False                      # the stream has had its first reset
        self._cal_key = None
        self.events: list[EngineEvent] = []
        self.stats = {"samples": 0, "unrouted": 0, "dropped": 0, "steps": 0, "nonfinite": 0}
        self.profile = StageTimes()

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
                self.pacer.sample(p.index, site, now)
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
            self.events.append(Calibrated(p.cfg.id, p.calibration))
        elif isinstance(cmd, SetMeasurements):
            sex, h, a, l = cmd.measurements
            try:
                m = check_measurements({"sex": sex, "height": h, "arm": a, "leg": l})
            except ValueError as e:
                raise EngineError("invalid_value", str(e)) from None
            p.set_measurements(m)
            self.events.append(PerformersChanged())
        else:
            raise EngineError("unknown_type", f"not an engine command: {type(cmd).__name__}")

    def _cal_event(self, p: Performer, message: str = "") -> None:
        c = p.calibrator
        p.last_state = c.state
        self.events.append(CalibrationProgress(p.cfg.id, c.state, c.remaining_s, message or c.reason))

    # -- pacing (pacing.Pacer) ---------------------------------------------------------

    def due(self, now: float) -> bool:
        return self.pacer.due(now)

    def wakeup(self, now: float) -> float:
        """When ``due`` may turn true without new input."""
        return self.pacer.wakeup(now)

    @property
    def next_t(self) -> float | None:
        return self.pacer.next_t

    # -- the frame ----------------------------------------------------------------------

    @torch.inference_mode()
    def step(self, now: float, handoff_s: float = 0.0) -> list[PerformerPose]:
        """One frame for every performer; ``handoff_s`` (for the profile only): how long the
        frame waited between its last sample and this call."""
        prof = self.profile
        prof.begin(now, handoff_s)
        self.pacer.advance(now)
        self.stats["steps"] += 1
        ori_q, acc, state = self._assemble(now)
        prof.mark("assemble")
        self._run_calibrators(now)
        if self._fused:   # one graph from raw samples to quaternions (server.frame_graph)
            self._calibration_terms()
            prof.mark("calibration")
            self._restart_rows()
            out = self.stream.step_frame(ori_q, acc, self._w, self._s, self._o, self.offsets)
            prof.mark("model")
            root = self._translate(out["joint_positions"], out["acc_world"], out["root_ori"], ori_q)
            prof.mark("translation")
            lq, gq, pos = out["local_quats"], out["global_quats"], out["positions"] + root[:, None]
            good = out["good"] & np.isfinite(root).all(-1)
        else:
            self._calibration_terms()
            ori, acc = F.calibrated(ori_q, acc, self._w, self._wt, self._s, self._o)
            prof.mark("calibration")
            args, root_ori = F.model_inputs(ori, acc, getattr(self.stream, "wants_root", False))
            prof.mark("normalisation")
            self._restart_rows()
            out = self.stream.step(*args)
            prof.mark("model")
            joints = out["joint_positions"].numpy() if self.translation else None
            root = self._translate(joints, acc, root_ori, ori_q)
            prof.mark("translation")
            lq, gq, pos, good = F.kinematics(root_ori, out["global_rotations"].numpy(),
                                             out["local_rotations"].numpy(), root, self.offsets)
        prof.mark("fk")
        poses = self._poses(now, lq, gq, pos, good, state)
        prof.mark("poses")
        return poses

    def _assemble(self, now: float):
        """Every performer's latest samples and site states, read from the shared rows."""
        rows = self.rows
        ori_q, acc = rows.ori.copy(), rows.acc.copy()
        arrival = rows.arrival
        missing = np.isnan(arrival)
        degraded = (missing | ((now - arrival) > self._stale_after)).any(-1)
        seen = np.where(missing, -np.inf, arrival)
        t_last = seen.max(-1)
        newly = ~missing.any(-1) & ~self._active
        for i in np.flatnonzero(newly):  # all six sites heard: its row starts for real
            p = self.performers[i]
            p.active, p.needs_reset = True, True
        self._active |= newly
        if self._active.any():
            rate = np.sort(rows.rate_hz()[self._active], axis=1)[:, 2:4].mean(1).min()  # median of 6
            self.pacer.fast_grid = bool(rate > 1.25 * self.fps)
        return ori_q, acc, (degraded, t_last)

    def _run_calibrators(self, now: float) -> None:
        for p in self.performers:
            c = p.calibrator
            if not c.state.active:
                continue
            fr = p.assembler.frame(now)
            c.push(fr.ori, fr.acc, now, fr.degraded)
            if c.state != p.last_state:
                if c.state == CalibrationState.DONE:
                    p.calibration = c.result
                    p.needs_reset = True
                    self.events.append(Calibrated(p.cfg.id, p.calibration))
                self._cal_event(p)

    def _calibration_terms(self) -> None:
        """``Calibration.apply``'s terms for all performers at once (float32, ``W R S`` and
        ``W a - o``), stacked anew only when some performer's calibration changed."""
        cals = tuple(p.calibration or _IDENTITY for p in self.performers)
        # by identity, holding them: a freed calibration's id can never be mistaken for a new one's
        if self._cal_key is None or any(a is not b for a, b in zip(cals, self._cal_key)):
            self._cal_key = cals
            self._w = np.stack([c.world2body.numpy() for c in cals]).astype(np.float32)[:, None]
            self._wt = np.swapaxes(self._w[:, 0], -1, -2)
            self._s = np.stack([c.sensor2bone.numpy() for c in cals]).astype(np.float32)
            self._o = np.stack([c.acc_offset.numpy() for c in cals]).astype(np.float32)

    def _restart_rows(self) -> None:
        """Restart the model rows of performers that start, calibrate or change body."""
        rows = [p for p in self.performers if p.needs_reset]
        if not rows:
            return
        if not self._started or len(rows) == len(self.performers):
            rows = self.performers
            self.stream.reset(torch.stack([p.meas for p in rows]),
                              torch.stack([p.initial_pose() for p in rows]))
            self._started = True
        else:
            self.stream.reset_rows([p.index for p in rows], torch.stack([p.meas for p in rows]),
                                   torch.stack([p.initial_pose() for p in rows]))
        for p in rows:
            p.needs_reset = False
            if p.translator is not None:
                p.translator.reset()

    def _translate(self, joints, acc: np.ndarray, root_ori: np.ndarray, ori_q) -> np.ndarray:
        """Each performer's root position: the rest pelvis, or its translator's (from the
        model's ``joints (B, 19, 3)``, the calibrated accelerations, the raw shank
        quaternions: their angular rate is the same in any calibration)."""
        root = self.offsets[:, 0].copy()
        if self.translation:
            for p in self.performers:
                if p.active:
                    i = p.index
                    root[i] = p.translator.step(joints[i], root_ori[i], acc[i, 2:4],
                                                shank_quat=ori_q[i, 2:4], pelvis_acc=acc[i, 5])
        return root

    def _poses(self, now, lq, gq, pos, good, state) -> list[PerformerPose]:
        degraded, t_last = state
        t_us = int(round(now * 1e6))
        poses = []
        for p in self.performers:
            if not p.active:
                continue
            i = p.index
            vals = (lq[i], gq[i], pos[i])  # views of this frame's arrays, never written again
            if good[i]:
                p.last_good = vals
            else:
                self.stats["nonfinite"] += 1
                vals = p.last_good or _tpose(p)
            flags = P.DEGRADED if degraded[i] else 0
            if p.calibrator.state.active:
                flags |= P.CALIBRATING
            if p.calibration is None:
                flags |= P.NOT_CALIBRATED
            if self.translation:
                flags |= P.TRANSLATION
            last = t_last[i] if math.isfinite(t_last[i]) else now
            poses.append(PerformerPose(
                performer=p.cfg.id, seq=p.seq, t_us=t_us, local_quats=vals[0],
                root_position=vals[2][0] if self.translation else None,
                global_quats=vals[1], world_positions=vals[2], flags=flags,
                latency_us=max(0, int(round((now - last) * 1e6)))))
            p.seq += 1
        return poses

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
            state = c.state if c.state != CalibrationState.NONE or p.calibration is None else CalibrationState.DONE
            out.append(dict(performer=p.cfg.id, fps=fps, latency_ms=latency_ms,
                            degraded=fr.degraded, sites=sites, calibration_state=str(state),
                            remaining_s=c.remaining_s))
        return out


_IDENTITY = Calibration()


def _tpose(p: Performer):
    q = np.zeros((24, 4), np.float32)
    q[:, 0] = 1.0
    eye = np.broadcast_to(np.eye(3, dtype=np.float32), (24, 3, 3))
    return q, q.copy(), joint_positions_np(eye, p.offsets, p.offsets[0])
