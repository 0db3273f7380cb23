"""A recording re-run offline: the engine its server ran, rebuilt from the header, fed the
recorded samples, commands and ticks in order, gives the poses the live server made, bit for
bit (the tests hold every client's frames to it). Above ``recording`` (the file format) and
``engine``, so the format never imports the engine.
"""

from __future__ import annotations

from pathlib import Path

from ..outputs.protocol import ProtocolError, decode_client
from ..sensors.calibration import Calibration
from .config import PerformerConfig, check_measurements
from .engine import Engine, EngineError
from .recording import RecordingError, iter_records, read_header, record_samples


def offline_engine(path: str | Path, stream):
    """The engine a recording's server ran, rebuilt from its header (for ``run_offline``)."""
    h = read_header(path)
    try:
        perfs = [PerformerConfig(int(p["id"]), str(p["name"]), check_measurements(p["body"]),
                                 {(str(i), str(d)): int(s) for i, d, s in p["sites"]})
                 for p in h["performers"]]
        cals = {int(k): Calibration.from_json(v) for k, v in h.get("calibrations", {}).items()}
        return Engine(perfs, stream, float(h["fps"]), float(h["stale_after"]),
                      _translation(h["translation"]), cals)
    except (KeyError, TypeError, ValueError) as e:
        raise RecordingError(f"{path}: the header cannot rebuild its engine ({e})") from None


def _translation(v):
    """The header's translation: false, true (recordings from before the method choice:
    the gait step) or a method name; anything else cannot rebuild the engine."""
    if isinstance(v, (bool, str)):
        return v
    raise ValueError(f"translation {v!r}")


def run_offline(path: str | Path, engine) -> list:
    """Feed a recording's samples, commands and ticks to ``engine`` in their recorded
    order and times: the poses the live server made, again (bit for bit)."""
    poses = []
    for rec in iter_records(path):
        k = rec["k"]
        if k == "s":
            engine.ingest(record_samples(rec), rec["t"])
        elif k == "c":
            try:  # refused live too (and answered with an error): same state either way
                engine.command(decode_client(rec["cmd"]), rec["t"])
            except (ProtocolError, EngineError):
                pass
        elif k == "tick":
            poses.extend(engine.step(rec["t"]))
    return poses
