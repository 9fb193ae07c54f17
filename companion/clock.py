"""The companion's two clocks: wall time (one injected object) and vehicle time, from the
autopilot's own timestamps (``time_boot_ms``).

Wall time is read from one :class:`WallClock` (the process's monotonic clock) handed to the
companion; tests hand it a :class:`ManualClock` instead and move time by hand, with no real sleep.

Decisions happen every ``T`` seconds of *vehicle* time, so a simulator running faster than real
time gives the same decisions. Between two timestamps, and when none arrive (link lost), the
clock extrapolates with wall time times an estimated speed-up: ``--speedup-hint`` if given,
otherwise measured from the timestamps themselves (vehicle seconds per wall second over the last
~2 wall seconds). A timestamp older than the newest one (reordered or duplicated packet) is
ignored; one much older (> 10 s: the autopilot rebooted) resets the clock.
"""

from __future__ import annotations

import time

REBOOT_JUMP_S = 10.0
ESTIMATE_WINDOW_WALL_S = 2.0


class WallClock:
    """Wall time in seconds from an arbitrary origin (monotonic), and sleeping."""

    def now(self) -> float:
        return time.perf_counter()

    def sleep(self, seconds: float) -> None:
        time.sleep(seconds)


class ManualClock(WallClock):
    """Wall time that moves only when told to: ``advance(s)``, or a ``sleep(s)``, which returns at
    once, ``s`` later but at least ``resolution_s`` later (a real sleep never takes no time, and a
    loop that sleeps until a deadline must get there)."""

    def __init__(self, start_s: float = 0.0, resolution_s: float = 1e-6):
        self.t = float(start_s)
        self.resolution_s = resolution_s

    def now(self) -> float:
        return self.t

    def advance(self, seconds: float) -> None:
        self.t += float(seconds)

    def sleep(self, seconds: float) -> None:
        self.advance(max(self.resolution_s, seconds))


class VehicleClock:
    """``extrapolate=False`` (lockstep): vehicle time is the newest timestamp, nothing between; a
    vehicle in lockstep does not move on while we have not answered its tick."""

    def __init__(self, speedup_hint: float | None = None, wall=time.perf_counter, extrapolate: bool = True):
        self._wall = wall
        self.extrapolate = extrapolate
        self.hint = speedup_hint
        self.speedup = float(speedup_hint) if speedup_hint else 1.0
        self.last_vehicle_s: float | None = None
        self.last_wall_s = 0.0
        self._anchor: tuple[float, float] | None = None  # (vehicle_s, wall_s) window start
        self.reboots = 0
        self._last_now = 0.0

    @property
    def valid(self) -> bool:
        return self.last_vehicle_s is not None

    def update_ms(self, time_boot_ms: int, wall_s: float | None = None) -> bool:
        """Feed a vehicle timestamp; returns False if it is older than the newest (reordered/duplicate)."""
        w = self._wall() if wall_s is None else wall_s
        v = time_boot_ms / 1000.0
        last = self.last_vehicle_s
        if last is not None and v == last:
            return True  # several messages of the same instant (ATTITUDE, LOCAL_POSITION_NED, ...)
        if last is not None and v < last:
            if last - v > REBOOT_JUMP_S:
                self.reboots += 1
                self._anchor = None
                self._last_now = 0.0
            else:
                return False
        self.last_vehicle_s, self.last_wall_s = v, w
        if self._anchor is None:
            self._anchor = (v, w)
        else:
            av, aw = self._anchor
            if w - aw >= ESTIMATE_WINDOW_WALL_S and self.hint is None:
                self.speedup = max(1e-3, (v - av) / (w - aw))
                self._anchor = (v, w)
            elif self.hint is None and w - aw >= 0.2 and self.speedup == 1.0:
                self.speedup = max(1e-3, (v - av) / (w - aw))  # a first estimate early on
        return True

    def now(self, wall_s: float | None = None) -> float:
        """Best estimate of the current vehicle time in seconds (0 before any timestamp)."""
        if self.last_vehicle_s is None:
            return 0.0
        if not self.extrapolate:
            return self.last_vehicle_s
        w = self._wall() if wall_s is None else wall_s
        t = self.last_vehicle_s + max(0.0, w - self.last_wall_s) * self.speedup
        # never backwards: a fresh timestamp may land a little behind the extrapolation
        self._last_now = t = max(t, self._last_now)
        return t

    def wall_for(self, vehicle_dt_s: float) -> float:
        """Wall seconds corresponding to ``vehicle_dt_s`` at the current speed-up estimate."""
        return vehicle_dt_s / self.speedup
