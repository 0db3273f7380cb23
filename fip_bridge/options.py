"""Config options, checked where they are read: each input and output type declares its keys
as :class:`Option` (a checker, a default, a help line), so a mistake is one line naming the
key and what it expects; and the plugin loading both registries share. No dependencies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable


@dataclass(frozen=True)
class Option:
    """One config key of an input: ``check(value) -> value`` raises ``ValueError`` saying what
    is expected; ``default`` None means the key is optional with no default."""

    check: Callable[[Any], Any]
    default: Any = None
    help: str = ""
    required: bool = False


def port_number(v):
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 65535:
        raise ValueError(f"expected a UDP port number 0..65535 (0: any free one), got {v!r}")
    return v


def device_path(v):
    if not isinstance(v, str) or not v.strip():
        raise ValueError(f"expected a serial device path such as /dev/ttyUSB0 or COM3, got {v!r}")
    return v


def host_address(v):
    if not isinstance(v, str) or not v or len(v) > 255:
        raise ValueError(f"expected an address to listen on (0.0.0.0: every interface, "
                         f"127.0.0.1: this machine only), got {v!r}")
    return v


def number(lo: float, hi: float, integer: bool = False):
    def check(v):
        ok = not isinstance(v, bool) and isinstance(v, int if integer else (int, float))
        if not ok or not math.isfinite(v) or not lo <= v <= hi:
            raise ValueError(f"expected {'an integer' if integer else 'a number'} in "
                             f"[{lo:g}, {hi:g}], got {v!r}")
        return v
    return check


def text(v):
    if not isinstance(v, str) or not v or len(v) > 64:
        raise ValueError(f"expected a name of 1-64 characters, got {v!r}")
    return v


def boolean(v):
    if not isinstance(v, bool):
        raise ValueError(f"expected true or false, got {v!r}")
    return v


def check_options(d: dict, options: dict[str, "Option"], what: str) -> dict:
    """A raw table (its ``type`` aside) -> checked values with the defaults filled in; raises
    ``ValueError("key: what is expected")``."""
    out = {}
    for k, v in d.items():
        if k == "type":
            continue
        if k not in options:
            raise ValueError(f"{k}: not an option of {what} (its options: "
                             f"{', '.join(sorted(options))})")
        try:
            out[k] = options[k].check(v)
        except ValueError as e:
            raise ValueError(f"{k}: {e}") from None
    for k, o in options.items():
        if o.required and k not in out:
            raise ValueError(f"{k}: required ({o.help})")
        if o.default is not None:
            out.setdefault(k, o.default)
    return out


def load_plugins(group: str, builtin: dict, spec_type: type, kind: str, log) -> dict:
    """The built-in specs plus those registered under the entry-point ``group``: a plugin
    whose name is taken or that fails to load is logged and skipped, never fatal."""
    from importlib.metadata import entry_points
    found = dict(builtin)
    for ep in entry_points(group=group):
        if ep.name in found:
            log.warning("%s plugin %r (%s) ignored: the name is taken", kind, ep.name, ep.value)
            continue
        try:
            spec = ep.load()
            spec = spec if isinstance(spec, spec_type) else spec()
            if not isinstance(spec, spec_type):
                raise TypeError(f"{ep.value} is not an {spec_type.__name__}")
        except Exception as e:  # a broken plugin must not stop the others
            log.warning("%s plugin %r (%s) skipped: %s", kind, ep.name, ep.value, e)
            continue
        found[ep.name] = spec
    return found


def lookup(specs: dict, name: str, kind: str):
    """``specs[name]``, or a ``KeyError`` naming the known ones."""
    if name not in specs:
        raise KeyError(f"unknown {kind} type {name!r}; known: {', '.join(sorted(specs))}")
    return specs[name]
