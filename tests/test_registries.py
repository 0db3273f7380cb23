"""Input and output registries: every type checks its own options, unknown types are named,
outputs share one ``submit(pose, info, t)``, conventions are one table equal to frames.py;
and the command line's mistakes are one line each, never a traceback."""

from __future__ import annotations

import asyncio
import socket
import subprocess
import sys

import numpy as np
import pytest
import torch

from fip_bridge.body import frames, rotations
from fip_bridge.outputs import conventions
from fip_bridge.outputs.registry import available_outputs, check_output, get_output
from fip_bridge.outputs.vectors import sample_performers, sample_pose
from fip_bridge.sensors import registry
from fip_bridge.server.assign import SiteAssigner
from fip_bridge.server.config import ConfigError, ServerConfig, from_dict, load_config, parse_spec
from fip_bridge.server.config import _endpoint


def endpoint(spec: str, kind: str = "--input"):
    return _endpoint(parse_spec(spec), kind, 0)


def test_each_input_checks_its_own_options():
    assert endpoint("serial:port=/dev/ttyUSB0")["port"] == "/dev/ttyUSB0"
    assert endpoint("serial:port=COM3,baudrate=921600")["baudrate"] == 921600
    with pytest.raises(ConfigError, match=r"--input\[0\]: port: expected a serial device path"):
        endpoint("serial:port=9770")
    with pytest.raises(ConfigError, match="port: expected a UDP port number"):
        endpoint("udp:port=/dev/ttyUSB0")
    with pytest.raises(ConfigError, match="port: expected a UDP port number 0..65535"):
        endpoint("slimevr:port=99999")
    with pytest.raises(ConfigError, match=r"baud: not an option of input 'serial' \(its options: "):
        endpoint("serial:port=/dev/ttyUSB0,baud=9600")
    with pytest.raises(ConfigError, match="port: required"):
        endpoint("serial")
    d = endpoint("slimevr")
    assert (d["port"], d["name"], d["performer"]) == (6969, "slimevr", 0)
    # the same checks for a TOML file
    cfg = from_dict({"input": [{"type": "serial", "port": "/dev/ttyUSB0"}]})
    assert cfg.inputs[0]["port"] == "/dev/ttyUSB0"
    with pytest.raises(ConfigError, match=r"input\[0\]: conventions: unknown field"):
        from_dict({"input": [{"type": "udp", "conventions": {"units": "g"}}]})


def test_unknown_types_name_the_known_ones():
    with pytest.raises(ConfigError, match=r"unknown input type 'udpp'; known: osc, replay, serial, "
                       r"serial-frame, slimevr, udp"):
        endpoint("udpp:port=9770")
    with pytest.raises(ConfigError, match=r"unknown output type 'vmcc'; known: vmc, vrchat"):
        endpoint("vmcc", "--output")
    assert available_outputs() == ["vmc", "vrchat"]


def test_network_inputs_listen_on_the_lan_by_default(monkeypatch):
    monkeypatch.delenv("FIP_BRIDGE_SENSOR_HOST", raising=False)
    registry.reload()
    try:
        for kind in ("udp", "slimevr", "osc"):
            assert endpoint(kind)["host"] == "0.0.0.0"
            assert registry.get_input(kind).network
        assert endpoint("udp:host=127.0.0.1")["host"] == "127.0.0.1"
        assert not registry.get_input("serial").network
        assert ServerConfig().host == "127.0.0.1"   # the WebSocket side stays local
    finally:
        registry.reload()


def test_outputs_share_one_submit_and_describe_where_they_send():
    pose, info = sample_pose(), sample_performers()[0]

    async def main():
        got = []
        for kind in ("vmc", "vrchat"):
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
                rx.bind(("127.0.0.1", 0))
                rx.settimeout(2)
                c = check_output({"type": kind, "port": rx.getsockname()[1]})
                out = await get_output(kind).open(c, 100.0)
                assert out.submit(pose, info, 101.0) is True
                assert out.submit(pose, info, 101.001) is False   # the 60 Hz cap
                await asyncio.sleep(0.05)
                got.append((kind, len(rx.recv(2048)), out.describe()))
                out.close()
        return got

    got = asyncio.run(main())
    assert [g[0] for g in got] == ["vmc", "vrchat"] and all(g[1] > 0 for g in got)
    assert got[0][2].startswith("udp -> 127.0.0.1:") and "4 left_knee" in got[1][2]


def test_wiring_has_no_per_type_branches():
    from fip_bridge.server import wiring
    src = open(wiring.__file__).read()
    for name in ('"vmc"', '"vrchat"', "'vmc'", "'vrchat'", "VMCOutput", "VRChatOutput"):
        assert name not in src


@pytest.mark.parametrize("q", [torch.randn(4, dtype=torch.float64) for _ in range(3)])
def test_conventions_table_equals_frames(q):
    q = rotations.quat_normalize(q)
    p = torch.randn(3, dtype=torch.float64)
    np.testing.assert_allclose(conventions.quats(q.numpy(), "unity"),
                               frames.model_to_unity_quat(q).numpy(), atol=1e-12)
    np.testing.assert_allclose(conventions.positions(p.numpy(), "unity"),
                               frames.model_to_unity_position(p).numpy(), atol=1e-12)
    for name, t in conventions.TARGETS.items():   # every target: B R B^T for the quaternion
        b = torch.tensor(t.basis)
        want = frames.change_basis_rotations(b, rotations.quat_to_matrix(q))
        got = rotations.quat_to_matrix(torch.tensor(conventions.quats(q.numpy(), name)))
        np.testing.assert_allclose(got.numpy(), want.numpy(), atol=1e-12, err_msg=name)
    np.testing.assert_allclose(conventions.positions(np.array([0.0, 1.0, 0.0]), "unreal"),
                               [0.0, 0.0, 100.0])   # 1 m up is +Z 100 cm


def test_site_assigner_places_announced_trackers_and_lists_the_rest():
    cfg = ServerConfig()
    a = SiteAssigner(cfg.performers)
    line, changed = a.see("slimevr", "AA:0", "left_forearm")
    assert changed and "performer 0 left_forearm" in line
    assert cfg.performers[0].site_of("slimevr", "AA:0") == 0   # SENSOR_SITES order
    line, changed = a.see("slimevr", "BB:0", "left_forearm")   # the site is taken
    assert not changed and "already taken" in line and '"slimevr:BB:0" = "right_forearm"' in line
    line, changed = a.see("slimevr", "CC:0", None, described="left upper leg")
    assert "announces left upper leg, which FIP has no site for" in line
    assert a.see("slimevr", "CC:0", None) == (None, False)   # said once
    assert a.see("udp", "0:head", None) == (None, False)      # the default map has it


def run_cli(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "fip_bridge.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.slow
@pytest.mark.parametrize("args,needle", [
    (["--input", "udpp:port=9770"], "unknown input type 'udpp'; known: "),
    (["--input", "serial:port=9770"], "port: expected a serial device path"),
    (["--output", "vrchat:trackers=hip+tail"], "parts are hip, chest"),
    (["--port", "99999"], "--port: expected 0..65535"),
])
def test_mistakes_are_one_line(args, needle):
    r = run_cli("serve", "--seconds", "0.1", "--calibration-dir", "", *args)
    assert r.returncode != 0 and "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], r.stderr


@pytest.mark.slow
def test_busy_port_is_one_line(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = run_cli("serve", "--seconds", "1", "--calibration-dir", "", "--runner", "fast",
                    "--port", str(port))
    assert r.returncode != 0 and "Traceback" not in r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert f"port {port} " in last and "in use" in last and "--port" in last


def test_example_config_has_every_option_and_loads(tmp_path):
    import re
    from pathlib import Path
    path = Path(__file__).resolve().parents[1] / "examples" / "performers.toml"
    cfg = load_config(path)
    assert [p.name for p in cfg.performers] == ["Alex", "Sam"]
    assert [o["type"] for o in cfg.outputs] == ["vmc", "vrchat"]
    # the commented input tables are valid too
    text = re.sub(r"(?m)^# (\[\[input\]\]|[a-z_]+ += )", r"\1", path.read_text())
    (tmp_path / "all.toml").write_text(text)
    full = load_config(tmp_path / "all.toml")
    assert [d["type"] for d in full.inputs] == ["slimevr", "udp", "osc", "serial-frame", "replay"]
    import tomllib
    raw = tomllib.loads(text)   # the tables as written: checked configs carry every default
    for d in raw["input"]:      # every option an input declares appears in the example
        spec = registry.get_input(d["type"]) if d["type"] != "replay" else None
        if spec is not None:
            assert set(spec.options) <= set(d), (d["type"], set(spec.options) - set(d))
    for o in raw["output"]:
        assert set(get_output(o["type"]).options) <= set(o), o["type"]


def test_a_busy_input_port_says_what_to_do():
    import errno
    from fip_bridge.server.wiring import _why
    why = _why({"port": 6969}, OSError(errno.EADDRINUSE, "Address already in use"))
    assert "UDP port 6969 is in use" in why and "port=" in why


def test_calibration_results_reach_the_terminal(caplog):
    """Each calibration state is said once in the log (the terminal), a failure with what to do."""
    import logging
    from fip_bridge.server.wiring import InputsOutputs

    class Wired(InputsOutputs):
        def _cal_path(self, pid):
            return None

    w = Wired()
    with caplog.at_level(logging.INFO, logger="fip_bridge.server"):
        w._say_calibration(0, "countdown", 3.0, "")
        w._say_calibration(0, "countdown", 2.0, "")      # the same state: not repeated
        w._say_calibration(0, "failed", 0.0, "moved during the hold: a sensor turned 10.5 deg")
        w._say_calibration(0, "done", 0.0, "")
    text = [r.getMessage() for r in caplog.records]
    assert len(text) == 3 and "get into the T-pose" in text[0]
    assert "calibration failed: moved during the hold: a sensor turned 10.5 deg" in text[1]
    assert "stand still" in text[1] and "--calibrate" in text[1]
    assert text[2] == "performer 0: calibrated"
