"""A companion restarted mid-episode takes up the running episode instead of starting a new one.

The rUAVs (the emulator) announce their episode once it has started, each from its own system id,
at 1 Hz (docs/protocol.md): ``NAMED_VALUE_INT "EP_T0"`` (``time_boot_ms`` = the episode start t0),
``NAMED_VALUE_FLOAT "EP_B0"`` (its battery at t0, Wh) and, once it has left, ``LEFT_S``. When every
rUAV announces the same t0, a restarted companion keeps that t0, the same decision times
t0 + k*T, each rUAV's battery at t0 (the summary's harvest needs it) and the rUAVs that already
left; it sends the same ``EP_START``. Without an announcement there is no running episode and the
companion starts one as before.

If the vehicle is on the ground while an episode runs (the autopilot gave up: PX4 landed after its
offboard-loss failsafe), the companion does not re-arm mid-episode by surprise: it says so and
exits (FlightError, exit code 1).
"""

from __future__ import annotations

import math

from companion import autopilot as ap

LISTEN_VEHICLE_S = 1.5  # the announcements come at 1 Hz, with the battery reports
T0_TOLERANCE_MS = 1


class MidEpisodeOnGround(ap.FlightError):
    pass


class EpisodeRecords:
    """What the rUAVs announced about their running episode."""

    def __init__(self, sysids) -> None:
        self.sysids = tuple(sysids)
        self.t0_ms: dict[int, int] = {}
        self.b0_wh: dict[int, float] = {}

    def on_message(self, src: int, msg) -> bool:
        """Take an EP_T0 / EP_B0 from rUAV ``src``; True if it was one."""
        mtype = msg.get_type()
        name = _name(msg)
        if mtype == "NAMED_VALUE_INT" and name == "EP_T0" and msg.value == 1:
            self.t0_ms[src] = int(msg.time_boot_ms)
            return True
        if mtype == "NAMED_VALUE_FLOAT" and name == "EP_B0" and math.isfinite(msg.value) and msg.value >= 0:
            self.b0_wh[src] = float(msg.value)
            return True
        return False

    def complete(self) -> bool:
        return all(s in self.t0_ms and s in self.b0_wh for s in self.sysids)

    def running(self) -> int | None:
        """The t0 (vehicle ms) every rUAV announced, or None (none, partial, or inconsistent)."""
        if not self.complete():
            return None
        t0s = [self.t0_ms[s] for s in self.sysids]
        return t0s[0] if max(t0s) - min(t0s) <= T0_TOLERANCE_MS else None


def listen(records: EpisodeRecords, pilot) -> int | None:
    """Give the announcements one report period to arrive (a wait of ``pilot``, companion.pilot);
    the running episode's t0 (ms) or None."""
    if records.running() is None:
        try:
            pilot.wait_for(records.complete, "the rUAVs' episode announcements", vehicle_s=LISTEN_VEHICLE_S)
        except ap.LinkLost:
            raise
        except ap.FlightError:
            pass  # a timeout: no episode running, the normal case
    return records.running()


def refuse_if_landed_mid_episode(records: EpisodeRecords, airborne: bool, event) -> None:
    """An episode runs but the vehicle is on the ground: do not arm by surprise."""
    t0_ms = records.running()
    if t0_ms is not None and not airborne:
        event("mid_episode_on_ground", t0_ms=t0_ms)
        raise MidEpisodeOnGround(
            f"the rUAVs' episode (started at vehicle time {t0_ms / 1000:g} s) is still running, but the vehicle is "
            "on the ground (the autopilot gave up?): not arming mid-episode. Start a new episode (restart the rUAVs) "
            "to fly again")


def next_decision(t0_v: float, now_v: float, step_s: float) -> int:
    """The next decision due in a running episode: k with t0 + k*T not yet past (the same phase
    as before the restart)."""
    return max(0, math.ceil((now_v - t0_v) / step_s - 1e-9))


def _name(msg) -> str:
    n = msg.name
    if isinstance(n, bytes):
        n = n.decode("ascii", errors="replace")
    return str(n).rstrip("\x00")
