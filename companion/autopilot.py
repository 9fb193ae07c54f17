"""Autopilot flavours (PX4, ArduPilot): detection from HEARTBEAT, mode numbers, command results.

The companion flies PX4 in OFFBOARD and ArduCopter in GUIDED. Mode numbers are the autopilots'
own: PX4 ``custom_mode = main << 16 | sub << 24``, ArduCopter's flight-mode numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

from companion.mavlink import mavlink

PX4 = "px4"
ARDUPILOT = "ardupilot"

# PX4 main modes / auto sub modes (px4_custom_mode.h)
PX4_MAIN = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6, "STABILIZED": 7}
PX4_AUTO_SUB = {"READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6}
# ArduCopter flight modes (mode.h)
COPTER_MODES = {"STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
                "CIRCLE": 7, "LAND": 9, "DRIFT": 11, "SPORT": 13, "POSHOLD": 16, "BRAKE": 17}

SUPPORTED_AUTOPILOTS = {mavlink.MAV_AUTOPILOT_PX4: PX4, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA: ARDUPILOT}
# Heartbeats from these types are never the vehicle we fly.
NON_VEHICLE_TYPES = {mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_TYPE_GIMBAL,
                     mavlink.MAV_TYPE_ADSB, mavlink.MAV_TYPE_CAMERA, mavlink.MAV_TYPE_ANTENNA_TRACKER}


class FlightError(Exception):
    """The vehicle did not do what the companion needs (no ACK, refused command, timeout).

    Not a user error: the CLI reports it, writes the summary, and exits 1.
    """

    exit_code = 1


class CommandRefused(FlightError):
    pass


class CommandTimeout(FlightError):
    pass


class LinkLost(FlightError):
    """The autopilot's HEARTBEAT was lost during a wait outside the flight stages, and stayed lost."""


def flavour_of(heartbeat) -> str | None:
    """'px4' / 'ardupilot' for a vehicle's HEARTBEAT, None for anything we do not fly."""
    if heartbeat.type in NON_VEHICLE_TYPES:
        return None
    return SUPPORTED_AUTOPILOTS.get(heartbeat.autopilot)


@dataclass(frozen=True)
class ModeSpec:
    """A mode to command (MAV_CMD_DO_SET_MODE params 2, 3) and to recognise in HEARTBEAT."""

    name: str
    param2: float
    param3: float
    custom_mode: int  # as the HEARTBEAT reports it


def px4_mode(main: str, sub: str | None = None) -> ModeSpec:
    m = PX4_MAIN[main]
    s = PX4_AUTO_SUB[sub] if sub else 0
    return ModeSpec(f"{main}.{sub}" if sub else main, float(m), float(s), (m << 16) | (s << 24))


def copter_mode(name: str) -> ModeSpec:
    n = COPTER_MODES[name]
    return ModeSpec(name, float(n), 0.0, n)


def guided_mode(flavour: str) -> ModeSpec:
    """The mode the companion flies in: PX4 OFFBOARD, ArduCopter GUIDED."""
    return px4_mode("OFFBOARD") if flavour == PX4 else copter_mode("GUIDED")


def hold_mode(flavour: str) -> ModeSpec:
    return px4_mode("AUTO", "LOITER") if flavour == PX4 else copter_mode("BRAKE")


def land_mode(flavour: str) -> ModeSpec:
    return px4_mode("AUTO", "LAND") if flavour == PX4 else copter_mode("LAND")


# PX4's own reaction to lost offboard setpoints (COM_OBL_RC_ACT) that holds the vehicle where it is:
# Position (0, the default), Altitude (1), Hold (5). Its other choices (Manual, Return, Land,
# Terminate, Disarm) and every other mode are not ours to override.
PX4_SETPOINT_LOSS_FALLBACKS = (px4_mode("POSCTL"), px4_mode("ALTCTL"), px4_mode("AUTO", "LOITER"))


def is_setpoint_loss_fallback(flavour: str, custom_mode: int) -> bool:
    """Whether a mode the vehicle shows after a link loss is the autopilot's own fallback for lost
    setpoints, which the companion may undo (failsafe.resume_after_link_loss). ArduCopter's GUIDED
    has no such fallback (it holds the last position target), so a mode it shows after a link loss
    was chosen by someone else: the pilot, a GCS, or a failsafe such as RTL or LAND."""
    if flavour == PX4:
        return any(in_mode(flavour, custom_mode, m) for m in PX4_SETPOINT_LOSS_FALLBACKS)
    return False


def in_mode(flavour: str, custom_mode: int, spec: ModeSpec) -> bool:
    if flavour == PX4:
        main = (custom_mode >> 16) & 0xFF
        sub = (custom_mode >> 24) & 0xFF
        want_main = (spec.custom_mode >> 16) & 0xFF
        want_sub = (spec.custom_mode >> 24) & 0xFF
        return main == want_main and (want_sub == 0 or sub == want_sub)
    return custom_mode == spec.custom_mode


def mode_name(flavour: str | None, custom_mode: int) -> str:
    if flavour == PX4:
        main = (custom_mode >> 16) & 0xFF
        sub = (custom_mode >> 24) & 0xFF
        mname = next((k for k, v in PX4_MAIN.items() if v == main), str(main))
        if mname == "AUTO":
            sname = next((k for k, v in PX4_AUTO_SUB.items() if v == sub), str(sub))
            return f"AUTO.{sname}"
        return mname
    if flavour == ARDUPILOT:
        return next((k for k, v in COPTER_MODES.items() if v == custom_mode), str(custom_mode))
    return str(custom_mode)


def is_armed(heartbeat) -> bool:
    return bool(heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)



def takeoff_altitude_param(flavour: str, rel_alt_m: float) -> float:
    """MAV_CMD_NAV_TAKEOFF param 7.

    ArduCopter reads a relative altitude. PX4 reads an AMSL altitude, which the companion does not
    know without GPS; it sends NaN (PX4: "use MIS_TAKEOFF_ALT", which it sets beforehand) and
    OFFBOARD then climbs to the charging altitude anyway.
    """
    return float(rel_alt_m) if flavour == ARDUPILOT else float("nan")
