"""Config options, checked where they are read: each input and output type declares its keys
as :class:`Option` (a checker, a default, a help line), so a mistake is one line naming the
key and what it expects. No dependencies: the sensor and output registries both use it.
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
