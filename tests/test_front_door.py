"""The command line as a new user meets it: mistakes are one line that says what to do, and a
server streaming uncalibrated frames says so once, with how to calibrate."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from fip_bridge.server.demo_clip import DEMO_PATH

from live_fixtures import free_port

ROOT = Path(__file__).resolve().parents[1]


def fip_bridge(*argv: str, cwd: Path, timeout: float = 180) -> subprocess.CompletedProcess:
    env = {**os.environ, "HOME": str(cwd), "PYTHONUNBUFFERED": "1"}
    return subprocess.run([sys.executable, "-m", "fip_bridge.cli", *argv], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow
def test_demo_on_a_busy_port_says_so_in_one_line(tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        r = fip_bridge("demo", "--port", str(port), "--vmc", "off", "--seconds", "5", cwd=tmp_path)
    assert r.returncode != 0
    assert "Traceback" not in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert f"port {port}" in lines[0] and "in use" in lines[0] and "--port" in lines[0]


@pytest.mark.slow
def test_a_missing_config_file_is_named_in_one_line(tmp_path):
    r = fip_bridge("serve", "--config", "missing.toml", cwd=tmp_path, timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "[Errno" not in lines[0] and "Traceback" not in r.stderr
    assert lines[0].startswith("fip-bridge: error: config file missing.toml not found"), lines
    (tmp_path / "folder.toml").mkdir()
    r = fip_bridge("serve", "--config", "folder.toml", cwd=tmp_path, timeout=60)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        "fip-bridge: error: cannot read config file folder.toml: Is a directory"]


def _served(tmp_path, *extra: str) -> subprocess.CompletedProcess:
    r = fip_bridge("serve", "--input", f"replay:path={DEMO_PATH},loop=true", "--port",
                   str(free_port()), "--calibration-dir", "", "--seconds", "3", *extra,
                   cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    return r


@pytest.mark.slow
def test_uncalibrated_frames_are_said_once_with_how_to_calibrate(tmp_path):
    r = _served(tmp_path)   # ~180 frames, none calibrated
    said = [ln for ln in r.stderr.splitlines() if "not calibrated" in ln]
    assert len(said) == 1, r.stderr
    line = said[0]
    assert "performer 0" in line and "T-pose" in line and "--calibrate" in line
    assert "viewer" in line and '"calibrate"' in line


@pytest.mark.slow
def test_a_running_calibration_is_not_called_uncalibrated(tmp_path):
    r = _served(tmp_path, "--calibrate")   # counting down, then holding: the frames say so
    assert "not calibrated" not in r.stderr, r.stderr
    assert "calibration: get into the T-pose" in r.stderr


def test_every_optional_import_the_tests_skip_without_is_in_the_test_extra():
    """CI installs ``.[test]``; a package a test skips without must be in it, or CI never
    runs that test."""
    import re
    import tomllib
    from importlib.metadata import packages_distributions
    extra = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"]["test"]
    wanted = {re.split(r"[<>=!~ \[]", r, maxsplit=1)[0].lower() for r in extra}
    dists = packages_distributions()
    skipped = set()
    for f in (ROOT / "tests").glob("*.py"):
        skipped |= set(re.findall(r"importorskip\(\"([\w.]+)\"", f.read_text()))
    assert {"scipy.sparse", "anny", "onnxruntime"} <= skipped, skipped
    for mod in sorted(skipped):
        top = mod.split(".")[0]
        names = {d.lower() for d in dists.get(top, [top])}
        assert names & wanted, f"tests skip without {mod} ({names}); not in the test extra"
