"""Shared pieces of the tests on live sockets, processes and ptys, light enough for any of
them (no torch): a polling wait for asyncio tests, a socat pty pair (a virtual serial
cable) and Ctrl-C for a server process that never leaves it running."""

from __future__ import annotations

import asyncio
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest

needs_socat = pytest.mark.skipif(shutil.which("socat") is None, reason="socat not installed")


async def until(cond, timeout: float = 10.0, step: float = 0.01) -> None:
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, "timed out"
        await asyncio.sleep(step)


def interrupt(proc: subprocess.Popen, timeout: float = 30.0) -> int:
    """Ctrl-C to ``proc`` -> its exit code. One that does not stop in ``timeout`` is killed
    before the test fails, so it cannot eat the CPU of every test after it."""
    proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise AssertionError(f"the process did not stop within {timeout} s of Ctrl-C") from None


class Socat:
    """A pty pair: the program under test opens ``a``, the test writes ``b``. ``stop`` then
    ``start`` makes the port vanish and come back."""

    def __init__(self, tmp: Path):
        self.a, self.b, self.proc = str(tmp / "ttyA"), str(tmp / "ttyB"), None

    def start(self):
        self.proc = subprocess.Popen(
            ["socat", f"pty,raw,echo=0,link={self.a}", f"pty,raw,echo=0,link={self.b}"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        end = time.monotonic() + 5
        while not (Path(self.a).exists() and Path(self.b).exists()):
            assert time.monotonic() < end, "socat did not make its ptys"
            time.sleep(0.02)

    def stop(self):
        if self.proc is not None:
            self.proc.terminate()
            self.proc.wait(5)
            self.proc = None


def free_port(kind=socket.SOCK_STREAM) -> int:
    """A port on 127.0.0.1 that nothing listens on now (TCP, or UDP with SOCK_DGRAM)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
