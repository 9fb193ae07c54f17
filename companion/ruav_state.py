"""What the companion knows about each rUAV: latest battery, when it reported, whether it has left.

Rules (docs/model.md, "Deployment mapping"): an rUAV counts as gone (level 0) when it reports
``EMERGENCY``/``FAILED`` (it left), reports a battery below the reserve, or has been silent for
longer than ``failsafe.ruav_telemetry_timeout_s`` of vehicle time. Leaving is final; silence is
not: a silent rUAV that reports again (above the reserve) counts again. Impossible reports
(``decode_battery_status`` returns None: negative, > capacity, > 100 %) are ignored and counted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from companion.ruav_telemetry import decode_battery_status


@dataclass
class RuavState:
    index: int
    sysid: int
    battery_wh: float | None = None
    last_report_v: float | None = None  # vehicle time of the latest valid BATTERY_STATUS
    last_report_wall: float = 0.0  # perf_counter of its receipt (latency measurement)
    gone: bool = False
    gone_v: float | None = None  # vehicle time the companion learned it left
    left_s: float | None = None  # LEFT_S from the rUAV itself: flying time since t0
    stale: bool = False
    reports: int = 0
    invalid_reports: int = 0
    initial_wh: float | None = None  # battery at the episode start t0


@dataclass
class RuavTracker:
    sysids: tuple[int, ...]
    capacity_wh: float
    reserve_wh: float
    timeout_s: float
    ruavs: list[RuavState] = field(init=False)

    def __post_init__(self):
        self.ruavs = [RuavState(i, s) for i, s in enumerate(self.sysids)]
        self.by_sysid = {r.sysid: r for r in self.ruavs}

    def battery_status(self, sysid: int, msg, now_v: float, wall: float) -> tuple[RuavState | None, str | None]:
        """Apply a BATTERY_STATUS; returns (the rUAV, an event kind or None)."""
        r = self.by_sysid.get(sysid)
        if r is None:
            return None, None
        try:
            rep = decode_battery_status(msg, self.capacity_wh)
        except Exception:  # noqa: BLE001 - a malformed field must not stop the loop
            rep = None
        if rep is None:
            r.invalid_reports += 1
            return r, "ruav_invalid_battery"
        r.reports += 1
        r.battery_wh = rep.battery_wh
        r.last_report_v = now_v
        r.last_report_wall = wall
        event = None
        if r.stale:
            r.stale = False
            event = "ruav_telemetry_restored"
        if not r.gone and (rep.gone or rep.battery_wh < self.reserve_wh):
            r.gone = True
            r.gone_v = now_v
            event = "ruav_left"
        return r, event

    def left_time(self, sysid: int, value_s: float) -> RuavState | None:
        r = self.by_sysid.get(sysid)
        if r is None or not math.isfinite(value_s) or value_s < 0 or value_s > 1e7:
            return None
        r.left_s = float(value_s)
        return r

    def check_stale(self, now_v: float) -> list[RuavState]:
        """rUAVs that just became stale (silent for more than the timeout, in vehicle time)."""
        out = []
        for r in self.ruavs:
            if r.gone or r.stale:
                continue
            if r.last_report_v is None or now_v - r.last_report_v > self.timeout_s:
                if r.last_report_v is None and now_v < self.timeout_s:
                    continue
                r.stale = True
                out.append(r)
        return out

    def start_episode(self) -> None:
        """The batteries now are the episode's initial ones."""
        for r in self.ruavs:
            r.initial_wh = r.battery_wh

    def adopt_episode(self, t0_v: float, b0_wh: dict[int, float]) -> None:
        """A running episode taken up (companion.episode_resume): each rUAV's battery at t0, and
        those that left before we came back are gone since t0 + their leaving time."""
        for r in self.ruavs:
            r.initial_wh = b0_wh[r.sysid]
            if r.left_s is not None and not r.gone:
                r.gone, r.gone_v = True, t0_v + r.left_s

    def live(self, r: RuavState) -> bool:
        return not r.gone and not r.stale and r.battery_wh is not None and r.battery_wh >= self.reserve_wh

    def all_reported(self) -> bool:
        """Every rUAV has reported a battery, or (a restart mid-episode) that it has already left."""
        return all(r.battery_wh is not None or r.left_s is not None for r in self.ruavs)

    def all_left(self, now_v: float | None = None, end_factor: float = 1.0) -> bool:
        """Mission over: every rUAV has left, or has been silent for ``end_factor`` timeouts of
        vehicle time (all silent at once is more likely a link or process hiccup than the whole
        fleet leaving: give it time to come back)."""
        for r in self.ruavs:
            if r.gone:
                continue
            if not r.stale:
                return False
            if now_v is not None and r.last_report_v is not None and (
                    now_v - r.last_report_v < end_factor * self.timeout_s):
                return False
        return True
