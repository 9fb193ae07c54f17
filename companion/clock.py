"""The companion's two clocks: wall time (one injected object) and vehicle time, from the
autopilot's own timestamps (``time_boot_ms``).

Wall time is read from one :class:`WallClock` (the process's monotonic clock) handed to the
companion; tests hand it a :class:`ManualClock` instead and move time by hand, with no real sleep.

Decisions happen every ``T`` seconds of *vehicle* time, so a simulator running faster than real
time gives the same decisions. Vehicle time is the newest timestamp, never an extrapolation: no
speed-up is assumed or estimated. A timestamp older than the newest one (reordered or duplicated
packet) is ignored; one much older (> 10 s: the autopilot rebooted) resets the clock.
"""

from __future__ import annotations

import time

REBOOT_JUMP_S = 10.0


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
    """Vehicle time: the newest autopilot timestamp (in lockstep also the tick's time), nothing in
    between and nothing extrapolated: when no timestamp arrives, vehicle time stands still.

    ``last_wall_s`` is the wall time at which vehicle time last moved: how long the autopilot has
    been silent (a dead link has no vehicle clock; companion.pilot). ``rate()`` is the
    vehicle seconds per wall second over the whole flight, reported in the summary only."""

    def __init__(self, wall=time.perf_counter):
        self._wall = wall
        self.last_vehicle_s: float | None = None
        self.last_wall_s = 0.0
        self._first: tuple[float, float] | None = None  # (vehicle_s, wall_s) of the first timestamp
        self.reboots = 0

    @property
    def valid(self) -> bool:
        return self.last_vehicle_s is not None

    def update_ms(self, time_boot_ms: int, wall_s: float | None = None) -> bool:
        """Feed a vehicle timestamp; returns False if it is older than the newest (reordered/duplicate)."""
        v = time_boot_ms / 1000.0
        last = self.last_vehicle_s
        if last is not None and v == last:
            return True  # several messages of the same instant (ATTITUDE, LOCAL_POSITION_NED, ...)
        if last is not None and v < last:
            if last - v <= REBOOT_JUMP_S:
                return False
            self.reboots += 1
            self._first = None
        w = self._wall() if wall_s is None else wall_s
        self.last_vehicle_s, self.last_wall_s = v, w
        if self._first is None:
            self._first = (v, w)
        return True

    def now(self) -> float:
        """The current vehicle time in seconds: the newest timestamp (0 before any)."""
        return 0.0 if self.last_vehicle_s is None else self.last_vehicle_s

    def silent_wall_s(self, wall_s: float | None = None) -> float:
        """Wall seconds since vehicle time last moved (0 before any timestamp)."""
        if self.last_vehicle_s is None:
            return 0.0
        return max(0.0, (self._wall() if wall_s is None else wall_s) - self.last_wall_s)

    def rate(self) -> float | None:
        """Vehicle seconds per wall second since the first timestamp (a report, not used to fly)."""
        if self._first is None or self.last_wall_s <= self._first[1]:
            return None
        return (self.last_vehicle_s - self._first[0]) / (self.last_wall_s - self._first[1])
