"""Saved calibrations: one JSON file per performer (``performer-<id>.json``) in the server's
``calibration_dir``, read at start and written when a calibration finishes, so a performer
who calibrated once does not have to again after a restart."""

from __future__ import annotations

import logging
from pathlib import Path

from ..sensors.calibration import Calibration

log = logging.getLogger("fip_bridge.server")


class CalibrationFiles:
    """``folder`` None: nothing is read or kept."""

    def __init__(self, folder: str | Path | None):
        self.folder = Path(folder).expanduser() if folder else None

    def path(self, pid: int) -> Path | None:
        return None if self.folder is None else self.folder / f"performer-{pid}.json"

    def load(self, pids) -> dict[int, Calibration]:
        """The saved calibrations of performers ``pids``; a bad file is skipped with a warning."""
        out = {}
        for pid in pids:
            path = self.path(pid)
            if path is not None and path.is_file():
                try:
                    out[pid] = Calibration.load(path)  # bounded, validated
                    log.info("performer %d: calibration loaded from %s", pid, path)
                except (OSError, ValueError) as e:
                    log.warning("performer %d: ignoring %s: %s", pid, path, e)
        return out

    def save(self, pid: int, cal: Calibration) -> None:
        path = self.path(pid)
        if path is None:
            return
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp")
            tmp.write_text(cal.to_json())
            tmp.replace(path)  # atomic: a crash never leaves half a file
        except OSError as e:
            log.warning("performer %d: could not save calibration to %s: %s", pid, path, e)
