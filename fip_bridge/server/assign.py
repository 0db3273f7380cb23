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
