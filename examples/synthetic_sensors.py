"""What the ``send_*.py`` examples share: six synthetic sensors in a gentle swing, the
``--rate``/``--seconds`` options and the frame clock. Not run itself; the senders import it
from their own folder (a script's folder is on ``sys.path``, wherever it is run from).
"""

import argparse
import math
import time

from fip_bridge.body.joints import SENSOR_SITES


def sensor_state(k: int, t: float, still_s: float = 0.0):
    """Sensor k holds still for ``still_s`` seconds (a calibration hold), then swings about the
    world's vertical (Z up) and sways along its own X, easing in over a second."""
    if t < still_s:
        return (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    u = t - still_s
    gain = min(1.0, u)
    yaw = gain * 0.6 * math.sin(2 * math.pi * 0.5 * u + k)
    quat = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    acc = (gain * 0.8 * math.sin(2 * math.pi * 1.0 * u + k), 0.0, 0.0)
    return quat, acc


def sensor_states(t: float, still_s: float = 0.0) -> list[tuple]:
    """``(index, quat, acc)`` of each of the six sensors (``SENSOR_SITES`` order) at time t."""
    return [(k, *sensor_state(k, t, still_s)) for k in range(len(SENSOR_SITES))]


def parser(doc: str) -> argparse.ArgumentParser:
    """An argument parser described by the script's docstring, with the options all share."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--rate", type=float, default=60.0, help="frames per second")
    ap.add_argument("--seconds", type=float, default=0.0, help="0: until interrupted")
    ap.add_argument("--still", type=float, default=8.0, help="seconds to hold still at the start, "
                    "so the server's --calibrate (3 s countdown, 3 s hold) succeeds")
    return ap


def frames(rate: float, seconds: float):
    """Yield ``(n, t)``, frame number and seconds since the start, paced to ``rate`` frames
    per second against the start (no drift), for ``seconds`` (0: until interrupted)."""
    t0, n = time.monotonic(), 0
    while seconds <= 0 or time.monotonic() - t0 < seconds:
        yield n, time.monotonic() - t0
        n += 1
        time.sleep(max(0.0, t0 + n / rate - time.monotonic()))
