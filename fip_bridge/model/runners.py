"""The one place that turns a loaded model and a runner name into a streaming runner, for
the server (``serve --runner``), ``bench`` and ``evaluate --runner`` alike, so an accuracy
figure can always be measured on exactly the maths the server runs.

- ``eager``: ``FIPStream``, the reference (the model's own modules, frame by frame);
- ``fast``: ``FastFIPStream`` on torch (the same maths refactored, a few times fewer ops);
- ``onnx``: that step on ONNX Runtime, float32 (equal to ``eager`` to float rounding);
- ``onnx-int8``: that graph with every LSTM layer's product in int8
  (``onnx_export.quantize_int8``; the same accuracy and jitter, a fifth to a half faster);
- ``auto``: ``onnx-int8`` when ONNX Runtime is installed, else ``fast``.

Other architectures (the TransPose-style peer) always run their own stream. In the server,
``onnx`` and ``onnx-int8`` run the whole frame (calibration to quaternions) as one graph
(``server.frame_graph``), built on the same step graph.
"""

from __future__ import annotations

import argparse
import os

from .fip import FIP
from .stream import make_stream

RUNNERS = ("auto", "onnx-int8", "onnx", "fast", "eager")
_BACKEND = {"onnx-int8": "onnxruntime-int8", "onnx": "onnxruntime", "fast": "torch"}


def resolve_runner(runner: str) -> str:
    """``auto`` -> the runner it stands for on this install; anything else checked."""
    if runner not in RUNNERS:
        raise ValueError(f"runner must be one of {', '.join(RUNNERS)}, not {runner!r}")
    if runner == "auto":
        from .fast import onnxruntime_available
        return "onnx-int8" if onnxruntime_available() else "fast"
    return runner


def make_runner(model, runner: str = "eager", threads: int = 1):
    """A streaming runner of ``model`` (eval mode): ``reset``/``reset_rows``/``step``/``delay``.
    ``threads``: ONNX Runtime's intra-op threads (torch's are set process-wide)."""
    runner = resolve_runner(runner)
    if runner == "eager" or not isinstance(model, FIP):
        return make_stream(model)
    from .fast import FastFIPStream
    return FastFIPStream(model, backend=_BACKEND[runner], threads=threads)


def threads_arg(text: str) -> int | str:
    """argparse type of ``--threads``: ``auto`` or a count of at least 1."""
    if text == "auto":
        return text
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"'auto' or a whole number of at least 1, not {text!r}")
    return int(text)


def step_threads(threads: int | str) -> tuple[int, int]:
    """``--threads`` -> (threads below ``onnx_export.WIDE_ROWS`` performers, threads from there on).
    ``auto``: 1 and 2 (at 32 performers on 2 cores the model stage's median 2.54 -> 2.33 ms;
    one performer is faster on one thread, 0.86-1.0 ms against 1.05-1.23: README, "Measured")."""
    if threads == "auto":
        return 1, min(2, os.cpu_count() or 1)
    n = int(threads)
    if n < 1:
        raise ValueError(f"threads must be 'auto' or at least 1, not {threads!r}")
    return n, n
