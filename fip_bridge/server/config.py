"""Server configuration: performers, inputs and outputs, from a TOML file (``tomllib``) with
CLI flags on top. Everything is validated here, once, so the engine and the app can trust it.

A file looks like::

    [server]
    host = "127.0.0.1"          # listen address (127.0.0.1 unless you mean it)
    port = 8765
    token = ""                  # WebSocket clients must send ?token=... when set
    allow_origins = []          # web pages (besides the viewer) whose WebSockets are accepted
    fps = 60.0
    translation = false
    translation_method = "gait"  # or "contact": shank stillness and pelvis flight (motion/translation.py)
    calibration_dir = "~/.fip-bridge/calibration"

    [[input]]                   # one per transport; `type` names a registry input
    type = "udp"
    name = "udp"                # the instance name samples carry (default: the type)
    port = 6969                 # every other key goes to the transport as its config

    [[output]]
    type = "vmc"                # or "vrchat"
    host = "127.0.0.1"
    port = 39539
    performer = 0

    [[performer]]
    id = 0
    name = "Alex"
    measurements = { sex = 0, height = 1.70, arm = 0.49, leg = 0.82 }
    [performer.sites]           # "input:device" -> site; input "*" matches any input
    "udp:3" = "left_forearm"

A performer without a ``sites`` table takes the default map: device ``<site>`` or
``<site index>`` on any input (performer 0), and ``<id>/<site>`` (OSC) or ``<id>:<site>``
(UDP device id = performer id), so simple set-ups need no map at all.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

from ..body.joints import SENSOR_INDEX, SENSOR_SITES
from ..body.shapes import MEASUREMENT_NAMES
from ..outputs.protocol import MEASUREMENT_RANGES as _PROTOCOL_RANGES

# The shipped body table's median adult (sex 0): a fair guess until the performer says.
DEFAULT_MEASUREMENTS = {"sex": 0.0, "height": 1.70, "arm": 0.49, "leg": 0.82}
# The protocol's plausible ranges (metres), so a file and a client accept the same bodies.
MEASUREMENT_RANGES = {"sex": (0.0, 1.0), **_PROTOCOL_RANGES}
DEFAULT_CALIBRATION_DIR = "~/.fip-bridge/calibration"
MAX_PERFORMERS = 256


class ConfigError(ValueError):
    """A configuration mistake, with where it is."""


def check_measurements(m, where: str = "measurements") -> dict[str, float]:
    """A measurements mapping -> validated ``{sex, height, arm, leg}`` floats."""
    if not isinstance(m, dict):
        raise ConfigError(f"{where}: expected a table with {', '.join(MEASUREMENT_NAMES)}")
    out = dict(DEFAULT_MEASUREMENTS)
    for k, v in m.items():
        if k not in MEASUREMENT_RANGES:
            raise ConfigError(f"{where}: unknown measurement {k!r}")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(f"{where}.{k}: not a finite number: {v!r}")
        lo, hi = MEASUREMENT_RANGES[k]
        if not lo <= v <= hi:
            raise ConfigError(f"{where}.{k} = {v} outside [{lo}, {hi}] (metres; sex 0 or 1)")
        out[k] = float(v)
    if out["sex"] not in (0.0, 1.0):
        raise ConfigError(f"{where}.sex must be 0 (male) or 1 (female)")
    return out


def default_sites(pid: int) -> dict[tuple[str, str], int]:
    sites = {}
    for i, s in enumerate(SENSOR_SITES):
        for sep in ("/", ":"):   # OSC "<performer>/<site>", UDP "<device id>:<site>"
            sites[("*", f"{pid}{sep}{s}")] = i
            sites[("*", f"{pid}{sep}{i}")] = i
        if pid == 0:
            sites[("*", s)] = i
            sites[("*", str(i))] = i
    return sites


@dataclass
class PerformerConfig:
    id: int
    name: str
    measurements: dict[str, float]
    sites: dict[tuple[str, str], int]   # (input or "*", device) -> site index (FIP's order)

    def site_of(self, input_name: str, device: str) -> int | None:
        s = self.sites.get((input_name, device))
        return self.sites.get(("*", device)) if s is None else s


@dataclass
class ServerConfig:
    host: str = "127.0.0.1"
    port: int = 8765
    token: str | None = None
    fps: float = 60.0
    translation: bool = False
    translation_method: str = "gait"      # motion.translation.TRANSLATORS
    calibration_dir: str = DEFAULT_CALIBRATION_DIR
    queue: int = 120                      # per-client send queue, messages
    stale_after: float = 0.1              # a site silent this long marks frames degraded
    keep_warm: bool = True                # 1-2 performers: a throwaway model run before each frame (app.py)
    allow_origins: list[str] = field(default_factory=list)   # e.g. "https://show.example"
    performers: list[PerformerConfig] = field(default_factory=list)
    inputs: list[dict] = field(default_factory=list)
    outputs: list[dict] = field(default_factory=list)

    def __post_init__(self):
        if not self.performers:
            self.performers = [PerformerConfig(0, "performer", dict(DEFAULT_MEASUREMENTS),
                                               default_sites(0))]

    def performer(self, pid: int) -> PerformerConfig | None:
        return next((p for p in self.performers if p.id == pid), None)


def _performer(d: dict, k: int) -> PerformerConfig:
    where = f"performer[{k}]"
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: expected a table")
    pid = d.get("id", k)
    if isinstance(pid, bool) or not isinstance(pid, int) or not 0 <= pid < 2 ** 31:
        raise ConfigError(f"{where}.id: expected a non-negative integer, got {pid!r}")
    name = d.get("name", f"performer {pid}")
    if not isinstance(name, str) or len(name) > 64:
        raise ConfigError(f"{where}.name: expected a string of at most 64 characters")
    meas = check_measurements(d.get("measurements", {}), f"{where}.measurements")
    if "sites" not in d:
        return PerformerConfig(pid, name, meas, default_sites(pid))
    sites = {}
    if not isinstance(d["sites"], dict):
        raise ConfigError(f"{where}.sites: expected a table of \"input:device\" = \"site\"")
    for key, site in d["sites"].items():
        inp, sep, dev = key.partition(":")
        if not sep or not inp or not dev:
            raise ConfigError(f"{where}.sites: key {key!r} is not \"input:device\"")
        if site not in SENSOR_INDEX:
            raise ConfigError(f"{where}.sites[{key!r}]: {site!r} is not one of {', '.join(SENSOR_SITES)}")
        sites[(inp, dev)] = SENSOR_INDEX[site]
    return PerformerConfig(pid, name, meas, sites)


def _number(v, lo: float, hi: float) -> bool:
    return (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            and lo <= v <= hi)


def check_origin(origin, where: str) -> str:
    """``"https://host[:port]"`` as a browser sends it in ``Origin`` (no path, no slash)."""
    if not (isinstance(origin, str) and re.fullmatch(r"(?i)https?://[^/\s?#@]+", origin)):
        raise ConfigError(f"{where}: expected an origin like \"https://host:port\", got {origin!r}")
    return origin.lower()


def check_server(cfg: ServerConfig, where: str = "[server].") -> ServerConfig:
    """The server-level values' types and ranges, with one-line errors (in place); an empty
    token means none. ``where``: "[server]." (a file) or "--" (the flags)."""
    def need(ok: bool, key: str, want: str) -> None:
        if not ok:
            name = key.replace("_", "-") if where == "--" else key
            raise ConfigError(f"{where}{name}: expected {want}, got {getattr(cfg, key)!r}")
    need(isinstance(cfg.host, str) and 0 < len(cfg.host) <= 255, "host", "an address string")
    need(isinstance(cfg.port, int) and not isinstance(cfg.port, bool) and 0 <= cfg.port < 65536,
         "port", "0..65535")
    need(cfg.token is None or (isinstance(cfg.token, str) and len(cfg.token) <= 256
                               and cfg.token.isprintable() and " " not in cfg.token),
         "token", "a string of at most 256 printable characters, no spaces")
    need(_number(cfg.fps, 1, 240), "fps", "a number 1..240")
    need(isinstance(cfg.translation, bool), "translation", "true or false")
    need(cfg.translation_method in ("gait", "contact"), "translation_method", '"gait" or "contact"')
    need(isinstance(cfg.keep_warm, bool), "keep_warm", "true or false")
    need(isinstance(cfg.calibration_dir, str), "calibration_dir", "a path string ('' for none)")
    need(isinstance(cfg.queue, int) and not isinstance(cfg.queue, bool)
         and 2 <= cfg.queue <= 10_000, "queue", "an integer 2..10000")
    need(_number(cfg.stale_after, 0.001, 60.0), "stale_after", "seconds, 0.001..60")
    need(isinstance(cfg.allow_origins, list), "allow_origins", "a list of origins")
    cfg.allow_origins = [check_origin(o, f"{where}allow_origins") for o in cfg.allow_origins]
    cfg.token = cfg.token or None
    cfg.fps, cfg.stale_after = float(cfg.fps), float(cfg.stale_after)
    return cfg


def _endpoint(d: dict, kind: str, k: int) -> dict:
    """An input or output table, checked by the type that owns it (each declares its
    options: ``sensors.registry``, ``outputs.registry``)."""
    where = f"{kind}[{k}]"
    if not isinstance(d, dict) or not isinstance(d.get("type"), str):
        raise ConfigError(f"{where}: expected a table with a string `type`")
    from ..outputs.registry import check_output
    from ..sensors.registry import check_input
    from .replay import input_spec
    try:
        out = check_input(d, input_spec(d["type"])) if "input" in kind else check_output(d)
    except (KeyError, ValueError) as e:
        raise ConfigError(f"{where}: {e.args[0]}") from None
    out.setdefault("name", out["type"])
    return out


def from_dict(data: dict) -> ServerConfig:
    """A parsed TOML document -> validated ``ServerConfig``."""
    srv = data.get("server", {})
    if not isinstance(srv, dict):
        raise ConfigError("[server]: expected a table")
    known = {"host", "port", "token", "fps", "translation", "translation_method", "calibration_dir", "queue",
             "stale_after", "allow_origins", "keep_warm"}
    extra = set(srv) - known
    if extra:
        raise ConfigError(f"[server]: unknown keys {sorted(extra)}")
    cfg = ServerConfig(**{k: v for k, v in srv.items()})
    check_server(cfg)
    perf = data.get("performer", [])
    if not isinstance(perf, list) or len(perf) > MAX_PERFORMERS:
        raise ConfigError(f"[[performer]]: expected at most {MAX_PERFORMERS} performer tables")
    if perf:
        cfg.performers = [_performer(p, k) for k, p in enumerate(perf)]
    ids = [p.id for p in cfg.performers]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"[[performer]]: duplicate ids in {ids}")
    cfg.inputs = [_endpoint(d, "input", k) for k, d in enumerate(data.get("input", []))]
    cfg.outputs = [_endpoint(d, "output", k) for k, d in enumerate(data.get("output", []))]
    names = [d["name"] for d in cfg.inputs]
    if len(set(names)) != len(names):
        raise ConfigError(f"[[input]]: duplicate names {names}; give each a `name`")
    return cfg


def load_config(path: str | Path | None) -> ServerConfig:
    """The TOML file at ``path`` (None: the defaults: one performer, no inputs)."""
    if path is None:
        return ServerConfig()
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: {e}") from None
    except FileNotFoundError:
        raise ConfigError(f"config file {path} not found (examples/performers.toml shows "
                          f"every option)") from None
    except OSError as e:   # a folder, no permission
        raise ConfigError(f"cannot read config file {path}: {e.strerror or e}") from None
    try:
        return from_dict(data)
    except TypeError as e:   # a wrong key in a dataclass constructor
        raise ConfigError(f"{path}: {e}") from None


def apply_overrides(cfg: ServerConfig, args) -> ServerConfig:
    """CLI flags win over the file: --host, --port, --token, --fps, --translation,
    --calibration-dir, --input TYPE[:key=value,...] (added), --measurements (performer 0)."""
    cfg = replace(cfg, performers=list(cfg.performers), inputs=list(cfg.inputs),
                  outputs=list(cfg.outputs))
    for flag in ("host", "port", "token", "fps", "calibration_dir"):
        v = getattr(args, flag, None)
        if v is not None:
            setattr(cfg, flag, v)
    cfg.allow_origins = cfg.allow_origins + list(getattr(args, "allow_origin", None) or [])
    check_server(cfg, "--")
    tr = getattr(args, "translation", False)
    if tr:
        cfg.translation = True
        if isinstance(tr, str):   # serve --translation contact
            cfg.translation_method = tr
            check_server(cfg, "--")
    for spec in getattr(args, "input", None) or []:
        cfg.inputs.append(_endpoint(parse_spec(spec), "--input", len(cfg.inputs)))
    for spec in getattr(args, "output", None) or []:
        cfg.outputs.append(_endpoint(parse_spec(spec), "--output", len(cfg.outputs)))
    meas = getattr(args, "measurements", None)
    if meas:
        vals = dict(zip(MEASUREMENT_NAMES, meas))
        p0 = cfg.performers[0]
        cfg.performers[0] = replace(p0, measurements=check_measurements(vals, "--measurements"))
    return cfg


def parse_spec(spec: str) -> dict:
    """``"udp:port=6969,name=left"`` -> ``{"type": "udp", "port": 6969, "name": "left"}``;
    values that look like integers, floats or booleans become them."""
    kind, _, rest = spec.partition(":")
    out: dict = {"type": kind}
    for item in filter(None, rest.split(",")):
        k, sep, v = item.partition("=")
        if not sep or not k:
            raise ConfigError(f"{spec!r}: expected TYPE:key=value,...")
        out[k] = _scalar(v)
    return out


def _scalar(v: str):
    if v.lower() in ("true", "false"):
        return v.lower() == "true"
    for cast in (int, float):
        try:
            return cast(v)
        except ValueError:
            pass
    return v
