"""What the engine tells the app between frames: small frozen records, matched on type.

``Engine.events`` collects them in order during ``ingest``/``command``/``step``; the app
drains the list after each call and turns each into messages (``app.Server._events``).
"""

from __future__ import annotations

from dataclasses import dataclass

from ..sensors.calibration import Calibration, CalibrationState


@dataclass(frozen=True, slots=True)
class CalibrationProgress:
    """A performer's calibrator changed state (or was started): the ``calibration`` message."""

    performer: int
    state: CalibrationState
    remaining_s: float
    message: str = ""


@dataclass(frozen=True, slots=True)
class Calibrated:
    """A performer has a new calibration (a finished hold or a yaw reset): save it, and tell
    clients (their ``performers`` list says who is calibrated)."""

    performer: int
    calibration: Calibration


@dataclass(frozen=True, slots=True)
class PerformersChanged:
    """A performer's body changed (``set_measurements``): clients need the new rest offsets."""


EngineEvent = CalibrationProgress | Calibrated | PerformersChanged
