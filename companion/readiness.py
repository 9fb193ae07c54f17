"""Before arming: wait until the autopilot says it is ready, rather than arm and be refused.

Ready means both of:

* SYS_STATUS's ``onboard_control_sensors_health`` has ``MAV_SYS_STATUS_PREARM_CHECK`` set (PX4
  and ArduPilot both report their pre-arm checks there), and
* a LOCAL_POSITION_NED has arrived (the EKF has an origin and a position: the setpoints are in
  that frame).

A SYS_STATUS that does not list the pre-arm bit among the sensors present (an autopilot that does
not report it) counts as ready on that point. On timeout the message says what was missing and
repeats the autopilot's last words (its STATUSTEXTs: "PreArm: ...", "Preflight: GPS Vertical Pos
Drift too high", ...).
"""

from __future__ import annotations

from collections import deque

from companion import autopilot as ap
from companion.mavlink import mavlink

PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
# (D) Vehicle seconds to wait for readiness: ArduCopter SITL needs ~42 s from boot (EKF, GPS, the
# origin, then "EKF3 IMU0 is using GPS"); a PX4 that has just failed safe needs a while too.
READY_TIMEOUT_VEHICLE_S = 120.0
TEXTS_KEPT = 5


class Readiness:
    def __init__(self) -> None:
        self.sys_status_seen = False
        self.prearm_reported = False
        self.prearm_ok = False
        self.texts: deque[str] = deque(maxlen=TEXTS_KEPT)

    def on_sys_status(self, msg) -> None:
        self.sys_status_seen = True
        self.prearm_reported = bool(msg.onboard_control_sensors_present & PREARM)
        self.prearm_ok = bool(msg.onboard_control_sensors_health & PREARM)

    def on_text(self, text: str) -> None:
        self.texts.append(str(text).strip())

    def missing(self, vehicle) -> list[str]:
        """What still stands between the vehicle and arming (empty: ready)."""
        out = []
        if not self.sys_status_seen:
            out.append("no SYS_STATUS yet")
        elif self.prearm_reported and not self.prearm_ok:
            out.append("pre-arm checks not passing (SYS_STATUS health)")
        if vehicle.pos is None:
            out.append("no local position (LOCAL_POSITION_NED)")
        return out


def wait_until_ready(pilot, limit_vehicle_s: float = READY_TIMEOUT_VEHICLE_S) -> float:
    """Run the companion's loop (through ``pilot.wait_for``, companion.pilot) until ready; the vehicle
    seconds it took. Raises FlightError, with what was missing and the autopilot's last STATUSTEXTs,
    after ``limit_vehicle_s``."""
    r = pilot.readiness
    v0 = pilot.clock.now()
    if not r.missing(pilot.v):
        return 0.0
    pilot.event("waiting_for_readiness", missing=r.missing(pilot.v))
    try:
        pilot.wait_for(lambda: not r.missing(pilot.v), "the autopilot's readiness to arm", vehicle_s=limit_vehicle_s)
    except ap.LinkLost:
        raise
    except ap.FlightError as e:
        said = "; ".join(r.texts) if r.texts else "no STATUSTEXT"
        raise ap.FlightError(f"the autopilot did not become ready to arm within {limit_vehicle_s:g} vehicle s: "
                             f"{', '.join(r.missing(pilot.v))} (its last messages: {said})") from e
    took = pilot.clock.now() - v0
    pilot.event("ready_to_arm", waited_vehicle_s=round(took, 2))
    return took
