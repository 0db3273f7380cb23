"""Which performer and site each sensor is: zero-config assignment from what devices announce,
and the lines to paste for the rest. Sans-I/O: the server calls :meth:`SiteAssigner.see`
for every new ``(input, device)`` and prints what it returns.

- A device some performer's ``sites`` already map is left alone (the config wins).
- A device whose input announced a FIP site for it (SlimeVR's sensor position in packet 15:
  head, hip, lower arms, lower legs) goes to the input's ``performer`` (default 0) at that
  site, unless another device already took it there; the assignment is added to that
  performer's ``sites`` (so the WebSocket status and recordings see it) and reported.
- Anything else is reported once as unassigned, with the exact ``[performer.sites]`` line
  to paste (``"input:device" = "site"``) and the sites still free.
"""

from __future__ import annotations

from typing import NamedTuple

from ..body.joints import SENSOR_INDEX, SENSOR_SITES
from .config import PerformerConfig


def site_line(input_name: str, device: str, site: str) -> str:
    """The TOML line for a performer's ``[performer.sites]`` table."""
    return f'"{input_name}:{device}" = "{site}"'


class SiteAssigner:
    def __init__(self, performers: list[PerformerConfig]):
        self.performers = {p.id: p for p in performers}
        self.decided: dict[tuple[str, str], str] = {}   # (input, device) -> "config" | site | ""
        self.taken: dict[tuple[int, int], tuple[str, str]] = {}  # (performer, site) -> device

    def _mapped(self, input_name: str, device: str) -> bool:
        return any(p.site_of(input_name, device) is not None for p in self.performers.values())

    def free_sites(self, pid: int) -> list[str]:
        return [s for i, s in enumerate(SENSOR_SITES) if (pid, i) not in self.taken]

    def place(self, pid: int, key: tuple[str, str], site: str) -> None:
        """Put a device at a site (interactive assignment), as zero-config does."""
        self.taken[(pid, SENSOR_INDEX[site])] = key
        self.performers[pid].sites[key] = SENSOR_INDEX[site]
        self.decided[key] = site

    def entries(self, pid: int) -> dict[tuple[str, str], str]:
        """Every device placed on performer ``pid`` (zero-config or interactive), plus the
        sites its config maps to named devices, as ``{(input, device): site}``; for a site
        only the default map covers, its default keys (so writing a table keeps them)."""
        p = self.performers[pid]
        out = {key: SENSOR_SITES[i] for (q, i), key in sorted(self.taken.items()) if q == pid}
        for (inp, dev), i in p.sites.items():
            if (inp, dev) not in out and inp != "*":
                out[(inp, dev)] = SENSOR_SITES[i]
        have = set(out.values())
        for (inp, dev), i in p.sites.items():
            if inp == "*" and SENSOR_SITES[i] not in have:
                out[(inp, dev)] = SENSOR_SITES[i]
        return out

    def see(self, input_name: str, device: str, announced: str | None, performer: int = 0,
            described: str = "") -> tuple[str | None, bool]:
        """A device heard for the first time (or again, once it announced a position).
        -> (a line to print or None, whether performer sites changed)."""
        key = (input_name, device)
        prev = self.decided.get(key)
        if prev is not None and (prev or announced is None):
            return None, False
        if self._mapped(input_name, device):
            self.decided[key] = "config"
            return None, False
        p = self.performers.get(performer)
        if announced in SENSOR_INDEX and p is not None:
            site = SENSOR_INDEX[announced]
            if (performer, site) not in self.taken:
                self.taken[(performer, site)] = key
                p.sites[key] = site
                self.decided[key] = announced
                return (f"{input_name}: {device} announces its place: performer {performer} "
                        f"{announced} (zero-config; to pin it: {site_line(input_name, device, announced)})"), True
        if prev == "" and announced is None:
            return None, False
        self.decided[key] = ""
        why = (f"announces {described}, which FIP has no site for" if described and not announced
               else f"announces {announced}, already taken" if announced
               else "announces no body position")
        free = self.free_sites(performer) or list(SENSOR_SITES)
        return (f"{input_name}: {device} is not assigned ({why}); add under "
                f"[performer.sites] in your config: {site_line(input_name, device, free[0])} "
                f"(sites: {', '.join(free)})"), False


# -- interactive: "move the sensor on your left forearm now" ---------------------------------

class AssignEvent(NamedTuple):
    state: str      # "prompt", "assigned", "skipped" (the WebSocket ``assign`` message's states)
    site: str
    device: str     # "input:device" when assigned
    text: str       # the line for the terminal and the viewer

MOVE_DEG = 30.0      # a sensor turned this far from where it was at the prompt is "the one"
CLEAR_RATIO = 2.0    # ... and at least this many times further than any other candidate
WAIT_S = 20.0        # a prompt nobody answers is skipped after this long


def _angle_deg(q, r) -> float:
    import math
    d = abs(sum(a * b for a, b in zip(q, r)))
    return math.degrees(2.0 * math.acos(min(1.0, d)))


class AssignSession:
    """Asks for one site at a time and takes the unassigned sensor that clearly moves.
    ``push(input, device, quat, now)`` every sample of an unassigned device; ``poll(now)``
    for timeouts; both return :class:`AssignEvent` s. ``results`` maps site -> (input, device)."""

    def __init__(self, performer: int, sites: list[str], now: float, wait_s: float = WAIT_S):
        self.performer, self.todo, self.wait_s = performer, list(sites), wait_s
        self.results: dict[str, tuple[str, str]] = {}
        self.skipped: list[str] = []
        self.ref: dict[tuple[str, str], tuple] = {}
        self.used: set[tuple[str, str]] = set()
        self.lines: list[AssignEvent] = []
        self._last: dict[tuple[str, str], tuple] = {}
        self._prompt(now)

    @property
    def site(self) -> str | None:
        return self.todo[0] if self.todo else None

    @property
    def finished(self) -> bool:
        return not self.todo

    def _prompt(self, now: float) -> None:
        self.ref.clear()
        self._last.clear()
        self.since = now
        if self.todo:
            self.lines.append(AssignEvent("prompt", self.site, "", (
                f"performer {self.performer}: move the sensor on your "
                f"{self.site.replace('_', ' ')} now (turn it back and forth)")))

    def _take(self) -> list[AssignEvent]:
        out, self.lines = self.lines, []
        return out

    def push(self, input_name: str, device: str, quat, now: float) -> list[AssignEvent]:
        key = (input_name, device)
        if self.finished or key in self.used:
            return self._take()
        ref = self.ref.setdefault(key, tuple(quat))
        turned = _angle_deg(quat, ref)
        if turned >= MOVE_DEG:
            others = [_angle_deg(self._last.get(k, r), r) for k, r in self.ref.items() if k != key]
            if all(turned >= CLEAR_RATIO * o for o in others):
                site = self.todo.pop(0)
                self.results[site] = key
                self.used.add(key)
                self.lines.append(AssignEvent("assigned", site, f"{input_name}:{device}", (
                    f"performer {self.performer}: {site} <- {input_name}:{device}")))
                self._prompt(now)
        self._last[key] = tuple(quat)
        return self._take()

    def poll(self, now: float) -> list[AssignEvent]:
        if not self.finished and now - self.since > self.wait_s:
            site = self.todo.pop(0)
            self.skipped.append(site)
            self.lines.append(AssignEvent("skipped", site, "", (
                f"performer {self.performer}: no sensor moved for {site}; skipped")))
            self._prompt(now)
        return self._take()


def with_sites(text: str, pid: int, entries: dict[str, str], name: str = "",
               measurements: dict | None = None) -> str:
    """A config file's text with ``entries`` ("input:device" -> site) in performer ``pid``'s
    ``[performer.sites]``: lines for the same keys or sites replaced, the table or the
    performer added when missing. Comments and everything else are kept."""
    import re
    lines = text.splitlines()
    header = re.compile(r"^\s*\[")
    starts = [i for i, ln in enumerate(lines) if re.match(r"^\s*\[\[performer\]\]", ln)]
    new = [f'"{k}" = "{v}"' for k, v in entries.items()]
    for k, s in enumerate(starts):
        end = next((j for j in range(s + 1, len(lines)) if header.match(lines[j])
                    and not re.match(r"^\s*\[performer\.", lines[j])), len(lines))
        ids = [int(m.group(1)) for ln in lines[s:end]
               if (m := re.match(r"^\s*id\s*=\s*(\d+)", ln))]
        if (ids[0] if ids else k) != pid:
            continue
        t = next((j for j in range(s, end) if re.match(r"^\s*\[performer\.sites\]", lines[j])), None)
        if t is None:
            at = end
            while at > s + 1 and not lines[at - 1].strip():
                at -= 1
            return "\n".join(lines[:at] + ["[performer.sites]"] + new + lines[at:]) + "\n"
        t_end = next((j for j in range(t + 1, end) if header.match(lines[j])), end)
        sites = set(entries.values())
        keep = []
        for ln in lines[t + 1:t_end]:
            m = re.match(r'^\s*"([^"]+)"\s*=\s*"([^"]+)"', ln)
            if m and (m.group(1) in entries or m.group(2) in sites):
                continue
            keep.append(ln)
        while keep and not keep[-1].strip():
            keep.pop()
        tail = [""] if t_end < len(lines) else []
        return "\n".join(lines[:t + 1] + keep + new + tail + lines[t_end:]) + "\n"
    m = measurements or {}
    block = ["", "[[performer]]", f"id = {pid}"] + ([f'name = "{name}"'] if name else [])
    if m:
        block.append("measurements = { " + ", ".join(f"{k} = {v:g}" for k, v in m.items()) + " }")
    return "\n".join(lines + block + ["[performer.sites]"] + new) + "\n"
