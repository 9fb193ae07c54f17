"""The autopilot's EKF origin (GPS_GLOBAL_ORIGIN), which places a geographic mission's grid in its
local NED frame.

Why convert, rather than fly SET_POSITION_TARGET_GLOBAL_INT: both autopilots turn a global target
into a local one themselves, about the same origin. PX4's mavlink receiver projects the target's
lat/lon with the local position's reference (``MapProjection`` about ``ref_lat``/``ref_lon``,
altitude against ``ref_alt``); ArduCopter's GUIDED turns the ``Location`` into a vector from the EKF
origin (``Location::get_vector_from_origin_NEU``). Flying global gains no accuracy. Converting once
in the companion keeps everything it checks in one frame: the setpoint clamp, the nearest cell, the
LOCAL_POSITION_NED it reads back, the mock and both SITLs, the same code path for the local and the
geographic form. It also keeps the altitude relative to home, not to whichever global altitude
frame an autopilot applies to a global target. The conversion uses each autopilot's own projection
(companion.core.grid), so the vehicle flies to the latitude and longitude the mission means.

The cost: the companion needs the origin before it flies. ``wait_for_origin`` asks for it and waits
as part of readiness; no origin, no flight.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from companion.clock import VehicleClock
from companion.core.grid import GlobalOrigin
from companion.mavlink import mavlink
from companion.waiting import wait_readable

# (D) vehicle seconds to wait for the origin; ArduCopter SITL sets it ~16 s after boot ("EKF3 IMU0
# origin set"), PX4 SIH within ~4 s; readiness waits long before this is asked.
ORIGIN_TIMEOUT_VEHICLE_S = 30.0
REQUEST_EVERY_VEHICLE_S = 1.0
# (D) the wall-clock bound when vehicle time stands still (a silent link), vehicle seconds at 1x
WALL_LIMIT_FACTOR = 2.0


def request_message(target_system: int, target_component: int) -> mavlink.MAVLink_command_long_message:
    """MAV_CMD_REQUEST_MESSAGE for GPS_GLOBAL_ORIGIN (id 49)."""
    return mavlink.MAVLink_command_long_message(
        target_system, target_component, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
        mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, 0, 0, 0, 0, 0, 0)


def _time_boot_ms(msg) -> int | None:
    t = getattr(msg, "time_boot_ms", None)
    return t if isinstance(t, int) else None


def wait_for_origin(link, target_system: int, target_component: int = mavlink.MAV_COMP_ID_AUTOPILOT1,
                    timeout_vehicle_s: float = ORIGIN_TIMEOUT_VEHICLE_S,
                    on_message: Callable[[object], None] | None = None,
                    clock: VehicleClock | None = None,
                    wall: Callable[[], float] = time.monotonic) -> GlobalOrigin | str:
    """The autopilot's EKF origin, or one line saying why there is none.

    ``link`` has ``poll()`` (the messages waiting now) and ``send(msg)``, optionally ``fileno()``
    (the companion's Link, or a test's fake). A streamed GPS_GLOBAL_ORIGIN is taken as it comes;
    otherwise MAV_CMD_REQUEST_MESSAGE asks for it every ``REQUEST_EVERY_VEHICLE_S``. The deadline is
    in vehicle time (from the messages' ``time_boot_ms``), bounded in wall time too, so that a
    silent autopilot cannot hold the caller for ever. Every other message goes to ``on_message``."""
    clock = clock or VehicleClock()
    start_wall = wall()
    start_vehicle: float | None = clock.now() if clock.valid else None
    last_request: float | None = None
    last_result: str | None = None
    wall_limit = WALL_LIMIT_FACTOR * timeout_vehicle_s
    fileno = getattr(link, "fileno", None)
    while True:
        for msg in link.poll():
            if msg.get_srcSystem() != target_system:
                if on_message:
                    on_message(msg)
                continue
            t = _time_boot_ms(msg)
            if t is not None:
                clock.update_ms(t)
            mtype = msg.get_type()
            if mtype == "GPS_GLOBAL_ORIGIN":
                return GlobalOrigin.from_message(msg)
            if mtype == "COMMAND_ACK" and msg.command == mavlink.MAV_CMD_REQUEST_MESSAGE:
                if msg.result != mavlink.MAV_RESULT_ACCEPTED:
                    last_result = mavlink.enums["MAV_RESULT"][msg.result].name
            elif on_message:
                on_message(msg)
        now = clock.now() if clock.valid else None
        if now is not None and start_vehicle is None:
            start_vehicle = now
        # resent every second of vehicle time, or of wall time while no vehicle time has come
        stamp = now if now is not None else wall()
        if last_request is None or stamp - last_request >= REQUEST_EVERY_VEHICLE_S or stamp < last_request:
            link.send(request_message(target_system, target_component))
            last_request = stamp
        waited_vehicle = 0.0 if now is None or start_vehicle is None else now - start_vehicle
        waited_wall = wall() - start_wall
        if waited_vehicle >= timeout_vehicle_s or waited_wall >= wall_limit:
            why = (f"the request was answered {last_result}" if last_result
                   else "no GPS_GLOBAL_ORIGIN streamed or sent on request")
            if now is None:
                why = "no message with a vehicle timestamp from the autopilot"
            return (f"no EKF origin from system {target_system} within {timeout_vehicle_s:g} vehicle s: {why}; "
                    "a geographic mission cannot be placed without one (a GPS fix sets it)")
        fd = fileno() if callable(fileno) else None
        wait_readable([fd], 0.02)
