"""What differs between a PX4 and an ArduPilot copter, as far as a client can see it: the
HEARTBEAT's autopilot and mode encoding, the mode names, the parameter set, and which mode plays
which role (external control, fallback, pilot override, landing...).

Mode names are pymavlink's ``mavutil.mode_string_v10`` names, so a client that prints the mode
sees what it would see on the real autopilot (PX4: POSCTL, OFFBOARD, TAKEOFF (AUTO.TAKEOFF),
LOITER (AUTO.LOITER), LAND (AUTO.LAND), RTL; ArduPilot copter: STABILIZE, GUIDED, LOITER, RTL, LAND).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from companion.mavlink import mavlink, mavutil

PX4_AUTO_FLAGS = (mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                  | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED)

# parameter name -> (default value, MAV_PARAM_TYPE); the set a client of this project may touch.
PX4_PARAMS: dict[str, tuple[float, int]] = {
    "COM_OF_LOSS_T": (1.0, mavlink.MAV_PARAM_TYPE_REAL32),     # offboard loss timeout, s
    "COM_OBL_RC_ACT": (0, mavlink.MAV_PARAM_TYPE_INT32),       # 0: fall back to Position mode
    "COM_DISARM_LAND": (2.0, mavlink.MAV_PARAM_TYPE_REAL32),   # auto-disarm after landing, s
    "COM_DISARM_PRFLT": (10.0, mavlink.MAV_PARAM_TYPE_REAL32),  # auto-disarm if no takeoff, s
    "MIS_TAKEOFF_ALT": (2.5, mavlink.MAV_PARAM_TYPE_REAL32),   # default takeoff altitude, m
    "MPC_XY_VEL_MAX": (12.0, mavlink.MAV_PARAM_TYPE_REAL32),   # PX4 v1.16 stock (tests/test_conformance)
    "MPC_ACC_HOR_MAX": (5.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "MPC_XY_CRUISE": (5.0, mavlink.MAV_PARAM_TYPE_REAL32),     # informative only
    "MPC_Z_VEL_MAX_UP": (3.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "MPC_Z_VEL_MAX_DN": (1.5, mavlink.MAV_PARAM_TYPE_REAL32),
    "MPC_LAND_SPEED": (0.7, mavlink.MAV_PARAM_TYPE_REAL32),
    "MPC_TKO_SPEED": (1.5, mavlink.MAV_PARAM_TYPE_REAL32),
    "NAV_DLL_ACT": (0, mavlink.MAV_PARAM_TYPE_INT32),          # data-link loss action (0: none)
    "NAV_RCL_ACT": (2, mavlink.MAV_PARAM_TYPE_INT32),          # RC loss action, informative only
    "COM_RC_IN_MODE": (1, mavlink.MAV_PARAM_TYPE_INT32),       # SITL's rcS: joystick only (no RC here)
    "COM_DL_LOSS_T": (10, mavlink.MAV_PARAM_TYPE_INT32),
    "COM_OBC_LOSS_T": (5.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "SYS_AUTOSTART": (4001, mavlink.MAV_PARAM_TYPE_INT32),
    "MAV_SYS_ID": (1, mavlink.MAV_PARAM_TYPE_INT32),
    # geofence (navigator/geofence_params.c): action 0 none, 1 warning, 2 Hold, 3 Return, 4 terminate, 5 Land
    "GF_ACTION": (2, mavlink.MAV_PARAM_TYPE_INT32),
    "GF_MAX_HOR_DIST": (0.0, mavlink.MAV_PARAM_TYPE_REAL32),   # m from home, 0: off
    "GF_MAX_VER_DIST": (0.0, mavlink.MAV_PARAM_TYPE_REAL32),   # m above home, 0: off
    "GF_SOURCE": (0, mavlink.MAV_PARAM_TYPE_INT32),            # informative only
    "GF_PREDICT": (0, mavlink.MAV_PARAM_TYPE_INT32),           # informative only
}

ARDUPILOT_PARAMS: dict[str, tuple[float, int]] = {
    "WPNAV_SPEED": (1000.0, mavlink.MAV_PARAM_TYPE_REAL32),    # cm/s; ArduCopter 4.7 stock (test_conformance)
    "WPNAV_ACCEL": (250.0, mavlink.MAV_PARAM_TYPE_REAL32),     # cm/s/s
    "WPNAV_SPEED_UP": (250.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "WPNAV_SPEED_DN": (150.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "LAND_SPEED": (50, mavlink.MAV_PARAM_TYPE_INT16),          # cm/s, final descent
    "DISARM_DELAY": (10, mavlink.MAV_PARAM_TYPE_INT8),         # s, auto-disarm on the ground
    "FS_GCS_ENABLE": (0, mavlink.MAV_PARAM_TYPE_INT8),         # GCS (companion) loss failsafe: off
    "FS_GCS_TIMEOUT": (5.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "FS_OPTIONS": (16, mavlink.MAV_PARAM_TYPE_INT32),
    "GUID_TIMEOUT": (3.0, mavlink.MAV_PARAM_TYPE_REAL32),      # informative only
    "SYSID_THISMAV": (1, mavlink.MAV_PARAM_TYPE_INT16),
    "FRAME_CLASS": (1, mavlink.MAV_PARAM_TYPE_INT8),           # quad
    # geofence (AC_Fence): copter defaults
    "FENCE_ENABLE": (0, mavlink.MAV_PARAM_TYPE_INT8),
    "FENCE_TYPE": (7, mavlink.MAV_PARAM_TYPE_INT8),            # bits: 1 max alt, 2 circle, 4 polygon, 8 min alt
    "FENCE_ACTION": (1, mavlink.MAV_PARAM_TYPE_INT8),          # 0 report, 1 RTL or land, 2 land, 3/5 SmartRTL, 4 brake
    "FENCE_ALT_MAX": (100.0, mavlink.MAV_PARAM_TYPE_REAL32),   # m above home
    "FENCE_ALT_MIN": (-10.0, mavlink.MAV_PARAM_TYPE_REAL32),   # informative only
    "FENCE_RADIUS": (300.0, mavlink.MAV_PARAM_TYPE_REAL32),    # m, the circle about home
    "FENCE_MARGIN": (2.0, mavlink.MAV_PARAM_TYPE_REAL32),      # informative only
}


@dataclass(frozen=True)
class Flavour:
    name: str                      # "px4" | "ardupilot"
    autopilot: int                 # MAV_AUTOPILOT_*
    boot_mode: str
    external_mode: str             # the mode a companion flies in: OFFBOARD | GUIDED
    fallback_mode: str             # where PX4 goes when the offboard stream is lost
    override_mode: str             # where the "pilot" switches on an override
    takeoff_mode: str | None       # PX4 climbs in AUTO.TAKEOFF; ArduPilot stays in GUIDED
    after_takeoff_mode: str | None
    land_mode: str
    rtl_mode: str
    armable_modes: frozenset[str]
    params: dict[str, tuple[float, int]] = field(default_factory=dict)
    # flight software version reported in AUTOPILOT_VERSION (major, minor, patch)
    version: tuple[int, int, int] = (1, 0, 0)

    @property
    def is_px4(self) -> bool:
        return self.name == "px4"

    def modes(self) -> tuple[str, ...]:
        if self.is_px4:
            return tuple(mavutil.px4_map)
        return tuple(mavutil.mode_mapping_acm.values())

    def encode(self, mode: str, armed: bool) -> tuple[int, int]:
        """(base_mode, custom_mode) for the HEARTBEAT."""
        armed_flag = mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
        if self.is_px4:
            base, main, sub = mavutil.px4_map[mode]
            return base | armed_flag, (main << 16) | (sub << 24)
        number = {v: k for k, v in mavutil.mode_mapping_acm.items()}[mode]
        base = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
        if mode in ("GUIDED", "AUTO", "RTL", "LAND", "LOITER", "POSHOLD", "BRAKE", "SMART_RTL"):
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        return base | armed_flag, number

    def decode_custom(self, custom_mode: int) -> str | None:
        """Mode name for a 32-bit custom_mode as in HEARTBEAT / SET_MODE, None if unknown."""
        if self.is_px4:
            name = mavutil.interpret_px4_mode(0, custom_mode)
            return None if name == "UNKNOWN" else name
        return mavutil.mode_mapping_acm.get(int(custom_mode))

    def decode_do_set_mode(self, param1: float, param2: float, param3: float) -> str | None:
        """Mode name asked for by MAV_CMD_DO_SET_MODE (param1 base mode, param2/3 custom modes)."""
        if not all(math.isfinite(x) for x in (param1, param2)):
            return None
        if not int(param1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None
        if self.is_px4:
            main, sub = int(param2) & 0xFF, (int(param3) if math.isfinite(param3) else 0) & 0xFF
            if main == mavutil.PX4_CUSTOM_MAIN_MODE_AUTO and sub == 0:
                sub = mavutil.PX4_CUSTOM_SUB_MODE_AUTO_LOITER  # PX4: AUTO without sub mode = hold
            return self.decode_custom((main << 16) | (sub << 24))
        return self.decode_custom(int(param2))


PX4 = Flavour(
    name="px4", autopilot=mavlink.MAV_AUTOPILOT_PX4, boot_mode="LOITER", external_mode="OFFBOARD",
    fallback_mode="POSCTL", override_mode="POSCTL", takeoff_mode="TAKEOFF", after_takeoff_mode="LOITER",
    land_mode="LAND", rtl_mode="RTL",
    armable_modes=frozenset({"MANUAL", "STABILIZED", "ALTCTL", "POSCTL", "LOITER", "TAKEOFF", "OFFBOARD", "ACRO"}),
    params=PX4_PARAMS, version=(1, 16, 0))

ARDUPILOT = Flavour(
    name="ardupilot", autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, boot_mode="STABILIZE",
    external_mode="GUIDED", fallback_mode="LOITER", override_mode="LOITER", takeoff_mode=None,
    after_takeoff_mode=None, land_mode="LAND", rtl_mode="RTL",
    armable_modes=frozenset({"STABILIZE", "ALT_HOLD", "LOITER", "GUIDED", "POSHOLD", "ACRO", "SPORT"}),
    params=ARDUPILOT_PARAMS, version=(4, 5, 0))

FLAVOURS = {"px4": PX4, "ardupilot": ARDUPILOT}
