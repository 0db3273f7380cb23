"""Wrong types in a config file and hostile calibration files (issue 12, finding 6): every
one is a one-line ``ConfigError``/``ValueError`` naming the key, never a raw TypeError,
RecursionError or a value accepted that should not be."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tomllib

import pytest

from fip_bridge.sensors.calibration import MAX_ACC_OFFSET, Calibration
from fip_bridge.server.config import ConfigError, from_dict, load_config


@pytest.mark.parametrize("line, key", [
    ("token = 123", "token"), ("host = 123", "host"), ("calibration_dir = 5", "calibration_dir"),
    ('stale_after = "x"', "stale_after"), ("stale_after = -1.0", "stale_after"),
    ('translation = "yes"', "translation"), ("keep_warm = 1", "keep_warm"),
    ("port = true", "port"), ("fps = true", "fps"),
    ("queue = true", "queue"), ("fps = nan", "fps"), ('token = "a b"', "token"),
    ('allow_origins = "https://x.example"', "allow_origins"),
    ('allow_origins = ["https://x.example/path"]', "allow_origins"),
])
def test_wrong_server_types_are_one_line_errors(line, key):
    with pytest.raises(ConfigError, match=rf"^\[server\]\.{key}: expected ") as e:
        from_dict(tomllib.loads(f"[server]\n{line}\n"))
    assert "\n" not in str(e.value)


def test_an_output_rate_that_is_not_a_number_is_a_one_line_error():
    with pytest.raises(ConfigError, match=r"^output\[0\].*rate_hz: expected a number") as e:
        from_dict(tomllib.loads('[[output]]\ntype = "vmc"\nrate_hz = "fast"\n'))
    assert "\n" not in str(e.value)


def test_good_server_values_are_kept():
    cfg = from_dict(tomllib.loads('[server]\ntoken = "s3cret"\nstale_after = 1\n'
                                  'allow_origins = ["HTTPS://Show.Example:8443"]\n'))
    assert cfg.token == "s3cret" and cfg.stale_after == 1.0
    assert cfg.allow_origins == ["https://show.example:8443"]
    assert from_dict(tomllib.loads('[server]\ntoken = ""\n')).token is None


@pytest.mark.slow
def test_the_cli_reports_a_bad_token_type_in_one_line(tmp_path):
    """``token = 123`` used to start, then fail every handshake with a traceback."""
    f = tmp_path / "bad.toml"
    f.write_text("[server]\ntoken = 123\n")
    r = subprocess.run([sys.executable, "-m", "fip_bridge.cli", "serve", "--config", str(f),
                        "--seconds", "0.1"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == [
        "fip-bridge: error: [server].token: expected a string of at most 256 printable "
        "characters, no spaces, got 123"]
    assert isinstance(load_config(None).token, type(None))


@pytest.mark.slow
@pytest.mark.parametrize("command", ["serve", "demo"])
def test_a_thread_count_it_cannot_use_is_a_one_line_error(command):
    r = subprocess.run([sys.executable, "-m", "fip_bridge.cli", command, "--threads", "0",
                        "--seconds", "0.1"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "--threads: 'auto' or a whole number of at least 1, not '0'" in r.stderr


def _good() -> dict:
    return json.loads(Calibration().to_json())


@pytest.mark.parametrize("change, why", [
    (lambda d: d.__setitem__("acc_offset", [[1e308, 0, 0]] * 6), "acc_offset"),
    (lambda d: d.__setitem__("acc_offset", [[MAX_ACC_OFFSET * 1.01, 0, 0]] * 6), "acc_offset"),
    (lambda d: d.__setitem__("acc_offset", [[True, 0, 0]] * 6), "acc_offset"),
    (lambda d: d.__setitem__("acc_offset", [["1", 0, 0]] * 6), "acc_offset"),
    (lambda d: d.__setitem__("acc_offset", [[0, 0]] * 6), "acc_offset"),
    (lambda d: d.__setitem__("world2body", [[1, 0, 0], [0, 1, 0]]), "world2body"),
    (lambda d: d.__setitem__("world2body", {"a": 1}), "world2body"),
    (lambda d: d.pop("sensor2bone"), "sensor2bone"),
    (lambda d: d.__setitem__("pose", ["tpose"]), "pose"),
    (lambda d: d.__setitem__("format", 7), "format"),
])
def test_bad_calibration_values_are_refused(change, why):
    d = _good()
    change(d)
    with pytest.raises(ValueError, match=why):
        Calibration.from_json(json.dumps(d))


@pytest.mark.parametrize("text, why", [
    ("[" * 100_000 + "]" * 100_000, "larger than"),
    ("[" * 20_000 + "]" * 20_000, "nested deeper"),
    ('{"format": "fip_bridge.calibration/1", "x": ' + "[" * 9 + "]" * 9 + "}", "nested deeper"),
    ("[1, 2]", "not a fip_bridge"), ("nul", "bad calibration"), ('"\\ud800"', "not a fip_bridge"),
    ('{"format": "fip_bridge.calibration/1", "world2body": NaN}', "world2body"),
])
def test_hostile_calibration_texts_are_value_errors(text, why):
    with pytest.raises(ValueError, match=why):
        Calibration.from_json(text)


def test_a_good_calibration_round_trips_and_strings_with_brackets_do_not_count_as_depth(tmp_path):
    d = _good()
    d["note"] = "[[[[[[[[[[ {{{{{{ \\\" ]]]"
    c = Calibration.from_json(json.dumps(d))
    assert c.pose == "tpose" and math.isclose(float(c.world2body[0, 0]), 1.0)
    p = tmp_path / "c.json"
    p.write_bytes(b"[" * 70_000)
    with pytest.raises(ValueError, match="larger than"):
        Calibration.load(p)
    p.write_text(c.to_json())
    assert Calibration.load(p).pose == "tpose"
