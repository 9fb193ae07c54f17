"""The mock multicopter's brain: modes, arming, takeoff/land, setpoints, the PX4 offboard rules,
commands and parameters (its telemetry messages: sim/standins/mock_vehicle/telemetry.py). No sockets and no
clock here: the server hands in each received message with the vehicle time, steps the physics, and
sends what comes back.

Every method takes ``now_s``, the vehicle time in seconds since boot; every timestamp sent is
derived from it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import ClassVar

from companion.mavlink import command_name, mavlink, result_name, text_field
from sim.standins.mock_vehicle.fence import FenceMixin
from sim.standins.mock_vehicle.flavours import Flavour
from sim.standins.mock_vehicle.kinematics import Kinematics, Limits
from sim.standins.mock_vehicle.params import ParamTable
from sim.standins.mock_vehicle.telemetry import REF_ALT_AMSL_M, TelemetryMixin

TAKEOFF_DONE_M = 0.2       # takeoff complete within this of the target altitude
FORCE_DISARM_MAGIC = 21196
MAX_TAKEOFF_ALT_M = 1000.0  # (D) a takeoff above this is refused as nonsense
ARDUPILOT_LAND_DISARM_S = 1.0
# (D) the preflight auto-disarm also waits this many wall floors (2 s wall by default) since arming,
# so that a client retrying a lost takeoff after ~1 s of wall time at speed-up 100 still finds it armed
PREFLIGHT_WALL_FLOOR_FACTOR = 10.0

BATTERY_DRAIN_PCT_PER_MIN = 0.5  # (D) armed; ~3 h of flight, longer than any mission here

EventSink = Callable[..., None]  # sink(kind, t_s, **fields)
# Accepted commands not worth an event line each (a client may send them often).
QUIET_COMMANDS = frozenset({mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES})

# Telemetry and its default rates (Hz of vehicle time); MAV_CMD_SET_MESSAGE_INTERVAL changes them.
DEFAULT_RATES_HZ: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
}


@dataclass
class Setpoint:
    t_s: float
    pos: list[float] | None
    vel: list[float] | None
    yaw_rad: float | None


@dataclass
class Faults:
    """The behavioural faults the vehicle itself applies (link faults live in the link layer)."""

    nak_commands: frozenset[int] = frozenset()   # MAV_CMD ids that never get a COMMAND_ACK
    refuse_modes: frozenset[str] = frozenset()   # mode names always refused
    refuse_fence: bool = False                   # every fence upload refused (MISSION_ACK DENIED)


@dataclass
class VehicleConfig:
    flavour: Flavour
    sysid: int = 1
    compid: int = mavlink.MAV_COMP_ID_AUTOPILOT1
    home_ned_m: tuple[float, float] = (0.0, 0.0)
    max_speed_m_s: float | None = None   # None: the flavour's parameter default
    max_accel_m_s2: float | None = None
    faults: Faults = field(default_factory=Faults)
    # (D) COM_OF_LOSS_T also waits this much wall time since the last setpoint (with a wall
    # clock set): at high speed-ups a client not scheduled for a few ms must not look lost.
    loss_wall_floor_s: float = 0.0


class MockVehicle(TelemetryMixin, FenceMixin):
    def __init__(self, cfg: VehicleConfig, events: EventSink | None = None):
        self.cfg = cfg
        self.fl = cfg.flavour
        self.events = events or (lambda kind, t_s, /, **kw: None)
        self.params = ParamTable(self.fl.params, bytewise=self.fl.is_px4)
        self._apply_mission_limits(cfg.max_speed_m_s, cfg.max_accel_m_s2)
        if "MAV_SYS_ID" in self.params:
            self.params.set("MAV_SYS_ID", cfg.sysid)
        if "SYSID_THISMAV" in self.params:
            self.params.set("SYSID_THISMAV", cfg.sysid)
        self.kin = Kinematics(limits=self._param_limits())
        self.kin.pos = [cfg.home_ned_m[0], cfg.home_ned_m[1], 0.0]
        self.home = (cfg.home_ned_m[0], cfg.home_ned_m[1], 0.0)
        self.mode = self.fl.boot_mode
        self.armed = False
        self.armed_at_s = 0.0
        self.armed_at_wall_s: float | None = None
        self.flown_since_arm = False
        self.on_ground_since_s: float | None = 0.0
        self.yaw_rad = 0.0
        self.hold_pos: list[float] | None = None
        self.takeoff_target: list[float] | None = None
        self.setpoint: Setpoint | None = None
        self.last_setpoint_s: float | None = None
        self.battery_pct = 100.0
        # Message rates are per link (PX4: per MAVLink instance; ArduPilot: per serial port). The
        # server sets current_link to the link a message came in on before handing it in.
        self._rates_by_link: dict[int, dict[int, float]] = {}
        self.current_link: int | None = None
        # PX4: no RC / joystick (the SITL's COM_RC_IN_MODE 1 with none connected). Position and
        # Altitude modes cannot run without it: in the air PX4 descends instead. The override fault
        # is a pilot on the sticks, so it brings manual control.
        self.manual_control = False
        # PX4's failsafe framework: set while a failsafe action it took (here: the offboard-loss
        # fallback) is active, cleared by a mode change or a disarm; the HEARTBEAT reports it as
        # MAV_STATE_CRITICAL (companion.failsafe_table)
        self.failsafe_active = False
        self._descend_reported = False
        self.counters: dict[str, int] = {"commands": 0, "unsupported_commands": 0, "setpoints": 0,
                                         "setpoints_ignored": 0, "naks_withheld": 0}
        self.boot_unix_s: float = 0.0  # set by the server: SYSTEM_TIME = boot_unix_s + now_s
        self.wall_clock: Callable[[], float] | None = None  # set by the server (time.monotonic)
        self.last_setpoint_wall_s: float | None = None
        self._fence_init()

    # ----------------------------------------------------------------- parameters -> limits
    def _apply_mission_limits(self, speed: float | None, accel: float | None) -> None:
        p = self.params
        if self.fl.is_px4:
            if speed is not None:
                p.set("MPC_XY_VEL_MAX", speed)
            if accel is not None:
                p.set("MPC_ACC_HOR_MAX", accel)
        else:
            if speed is not None:
                p.set("WPNAV_SPEED", speed * 100.0)
            if accel is not None:
                p.set("WPNAV_ACCEL", accel * 100.0)

    def _limits(self) -> Limits:
        lim = self._param_limits()
        if self.mode == self.fl.land_mode or self._descending_without_rc():  # the final descent's own speed
            land = self.params.get("MPC_LAND_SPEED") if self.fl.is_px4 else self.params.get("LAND_SPEED") / 100.0
            lim.max_speed_down_m_s = max(0.1, land)
        return lim

    def _param_limits(self) -> Limits:
        p = self.params
        if self.fl.is_px4:
            return Limits(max_speed_xy_m_s=p.get("MPC_XY_VEL_MAX"), max_accel_xy_m_s2=p.get("MPC_ACC_HOR_MAX"),
                          max_speed_up_m_s=p.get("MPC_Z_VEL_MAX_UP"), max_speed_down_m_s=p.get("MPC_Z_VEL_MAX_DN"),
                          max_accel_z_m_s2=min(3.0, p.get("MPC_ACC_HOR_MAX")))
        return Limits(max_speed_xy_m_s=p.get("WPNAV_SPEED") / 100.0, max_accel_xy_m_s2=p.get("WPNAV_ACCEL") / 100.0,
                      max_speed_up_m_s=p.get("WPNAV_SPEED_UP") / 100.0,
                      max_speed_down_m_s=p.get("WPNAV_SPEED_DN") / 100.0,
                      max_accel_z_m_s2=min(3.0, p.get("WPNAV_ACCEL") / 100.0))

    # ----------------------------------------------------------------- state helpers
    @property
    def in_air(self) -> bool:
        return not self.kin.on_ground or self.kin.vel[2] < -0.05

    def landed_state(self) -> int:
        if not self.armed and self.kin.on_ground:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.takeoff_target is not None:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.mode == self.fl.land_mode and self.in_air:
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR if self.in_air else mavlink.MAV_LANDED_STATE_ON_GROUND

    def _set_mode(self, mode: str, now_s: float, reason: str) -> None:
        if mode == self.mode:
            return
        old = self.mode
        self.mode = mode
        self.failsafe_active = False  # a mode change ends PX4's failsafe action (set again by the fallback)
        self.hold_pos = list(self.kin.pos)  # position-holding modes hold where the mode began
        if mode != self.fl.takeoff_mode and not (mode == self.fl.external_mode and not self.fl.is_px4):
            self.takeoff_target = None
        if mode == self.fl.external_mode:
            self.setpoint = self.setpoint if self.fl.is_px4 else None
        self.events("mode", now_s, mode=mode, previous=old, reason=reason)

    def _arm(self, now_s: float, reason: str) -> None:
        self.armed = True
        self.armed_at_s = now_s
        self.armed_at_wall_s = self.wall_clock() if self.wall_clock is not None else None
        self.flown_since_arm = False
        self.events("armed", now_s, reason=reason)

    def _disarm(self, now_s: float, reason: str) -> None:
        self.armed = False
        self.failsafe_active = False
        self.takeoff_target = None
        self.events("disarmed", now_s, reason=reason)

    def _start_takeoff(self, alt_rel_m: float, now_s: float) -> None:
        self.takeoff_target = [self.kin.pos[0], self.kin.pos[1], self.home[2] - alt_rel_m]
        self.events("takeoff", now_s, altitude_m=round(alt_rel_m, 3))

    def pilot_set_mode(self, mode: str, now_s: float) -> None:
        """A pilot on the RC switches the mode (the override fault); no command, no ACK."""
        self.manual_control = True
        self._set_mode(mode, now_s, reason="pilot")

    # ----------------------------------------------------------------- message rates (per link)
    def link_rates(self, link: int | None) -> dict[int, float]:
        """The message rates (Hz of vehicle time) on ``link`` (None: link 0)."""
        key = 0 if link is None else link
        if key not in self._rates_by_link:
            self._rates_by_link[key] = dict(DEFAULT_RATES_HZ)
        return self._rates_by_link[key]

    @property
    def rates_hz(self) -> dict[int, float]:
        """The rates on the link the current message came in on (link 0 outside a message)."""
        return self.link_rates(self.current_link)

    # ----------------------------------------------------------------- physics and timers
    def step(self, dt_s: float, now_s: float) -> None:
        """Advance the vehicle by ``dt_s`` to vehicle time ``now_s``."""
        self.kin.limits = self._limits()
        if self.armed:
            self.battery_pct = max(0.0, self.battery_pct - BATTERY_DRAIN_PCT_PER_MIN * dt_s / 60.0)
        self._check_offboard_loss(now_s)
        if not self.armed:
            if self.kin.on_ground:
                self.kin.hold_on_ground()
            else:
                self.kin.fall(dt_s)
        else:
            target_pos, target_vel, scale = self._control_target(now_s)
            if target_pos is None and target_vel is None and self.kin.on_ground:
                self.kin.hold_on_ground()
            else:
                if target_pos is not None and target_pos[2] > self.home[2]:
                    target_pos = [target_pos[0], target_pos[1], self.home[2]]
                self.kin.step(dt_s, target_pos, target_vel, scale)
        if self.in_air:
            self.flown_since_arm = self.flown_since_arm or self.armed
            self.on_ground_since_s = None
        elif self.on_ground_since_s is None:
            self.on_ground_since_s = now_s
            if self.flown_since_arm:
                self.events("landed", now_s)
        self._takeoff_progress(now_s)
        self._check_fence(now_s)
        self._auto_disarm(now_s)

    def _control_target(self, now_s: float) -> tuple[list[float] | None, list[float] | None, float]:
        """(position target, velocity target, horizontal speed scale) for the current mode."""
        m, fl = self.mode, self.fl
        if self.takeoff_target is not None:
            return self.takeoff_target, None, 1.0
        if m == fl.land_mode:
            return [self.kin.pos[0], self.kin.pos[1], self.home[2] + 1.0], None, 0.0
        if self._descending_without_rc():
            # PX4: "Matching flight task was not able to run" -> Descend (lands, then auto-disarms)
            if not self._descend_reported:
                self._descend_reported = True
                self.events("descend_no_manual_control", now_s, mode=m)
            return [self.kin.pos[0], self.kin.pos[1], self.home[2] + 1.0], None, 0.0
        if m == fl.rtl_mode:
            if math.hypot(self.kin.pos[0] - self.home[0], self.kin.pos[1] - self.home[1]) > 1.0 and self.in_air:
                return [self.home[0], self.home[1], self.kin.pos[2]], None, 1.0
            return [self.home[0], self.home[1], self.home[2] + 1.0], None, 1.0
        if m == fl.external_mode:
            sp = self.setpoint
            if not fl.is_px4 and not self.in_air:
                return None, None, 1.0  # ArduPilot GUIDED ignores targets until it has taken off
            if sp is None:
                return self.hold_pos, None, 1.0
            if sp.pos is not None:
                return sp.pos, sp.vel, 1.0
            if not fl.is_px4 and now_s - sp.t_s > self.params.get("GUID_TIMEOUT"):
                return None, [0.0, 0.0, 0.0], 1.0  # ArduPilot stops a stale velocity command
            return None, sp.vel, 1.0
        if not self.in_air:
            return None, None, 1.0  # a manual/position mode on the ground: idle
        return self.hold_pos or list(self.kin.pos), None, 1.0

    def _descending_without_rc(self) -> bool:
        return (self.fl.is_px4 and self.mode in PX4_MANUAL_CONTROL_MODES and not self.manual_control
                and self.armed and self.in_air and self.takeoff_target is None)

    def _takeoff_progress(self, now_s: float) -> None:
        t = self.takeoff_target
        if t is None or abs(self.kin.pos[2] - t[2]) > TAKEOFF_DONE_M:
            return
        self.takeoff_target = None
        self.hold_pos = list(t)
        self.events("takeoff_done", now_s, z_m=round(self.kin.pos[2], 3))
        if self.fl.after_takeoff_mode and self.mode == self.fl.takeoff_mode:
            self._set_mode(self.fl.after_takeoff_mode, now_s, reason="takeoff complete")
            self.hold_pos = list(t)

    def _auto_disarm(self, now_s: float) -> None:
        if not self.armed or self.in_air or self.takeoff_target is not None:
            return
        ground_s = now_s - (self.on_ground_since_s if self.on_ground_since_s is not None else now_s)
        if self.fl.is_px4:
            land_s, prflt_s = self.params.get("COM_DISARM_LAND"), self.params.get("COM_DISARM_PRFLT")
        else:
            land_s, prflt_s = ARDUPILOT_LAND_DISARM_S, self.params.get("DISARM_DELAY")
        if self.flown_since_arm and land_s > 0 and ground_s > land_s:
            self._disarm(now_s, reason="auto-disarm after landing")
        elif (not self.flown_since_arm and prflt_s > 0 and now_s - self.armed_at_s > prflt_s
              and self._wall_since(self.armed_at_wall_s) >= PREFLIGHT_WALL_FLOOR_FACTOR * self.cfg.loss_wall_floor_s
              and not (self.mode == self.fl.external_mode and self.fl.is_px4 and self._offboard_wants_up())):
            self._disarm(now_s, reason="auto-disarm: no takeoff")

    def _wall_since(self, wall_s: float | None) -> float:
        """Wall seconds since ``wall_s`` (infinite without a wall clock: only vehicle time counts)."""
        if self.wall_clock is None or wall_s is None:
            return math.inf
        return self.wall_clock() - wall_s

    def _offboard_wants_up(self) -> bool:
        sp = self.setpoint
        return sp is not None and ((sp.pos is not None and sp.pos[2] < self.home[2] - 0.1)
                                   or (sp.vel is not None and sp.vel[2] < 0))

    # ----------------------------------------------------------------- PX4 offboard rules
    def offboard_signal_ok(self, now_s: float) -> bool:
        """PX4's offboard signal: the last setpoint is recent, within COM_OF_LOSS_T (vehicle time).

        As PX4's commander (HealthAndArmingChecks/checks/offboardCheck.cpp): no stream length or
        rate is required, so one setpoint and then the switch (MAVSDK's offboard flow) is accepted.
        (D) With a wall clock and a wall floor, a setpoint less than the floor ago in wall time is
        still recent: at speed-up 100, 1 vehicle s is 10 ms, one scheduling hiccup."""
        last = self.last_setpoint_s
        if last is None:
            return False
        if now_s - last <= self.params.get("COM_OF_LOSS_T"):
            return True
        return (self.wall_clock is not None and self.last_setpoint_wall_s is not None
                and self.wall_clock() - self.last_setpoint_wall_s < self.cfg.loss_wall_floor_s)

    def _check_offboard_loss(self, now_s: float) -> None:
        # PX4's failsafes act only while armed: a disarmed vehicle stays in OFFBOARD
        if not self.fl.is_px4 or self.mode != self.fl.external_mode or not self.armed:
            return
        last = self.last_setpoint_s
        if not self.offboard_signal_ok(now_s):
            self.events("offboard_lost", now_s, last_setpoint_s=None if last is None else round(last, 3))
            self._set_mode(self._offboard_loss_mode(), now_s, reason="offboard setpoints lost")
            self.failsafe_active = True
            # PX4's commander (failsafe/framework.cpp, notifyUser): mavlink_log_critical
            self.outbox.append(_statustext(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe activated"))

    def _offboard_loss_mode(self) -> str:
        """PX4's COM_OBL_RC_ACT: 0 Position (the flavour's fallback), 1 Altitude, 2 Manual, 3 Return,
        4 Land, 5 Hold; other values (terminate, disarm) are not modelled: Position."""
        act = int(self.params.get("COM_OBL_RC_ACT")) if "COM_OBL_RC_ACT" in self.params else 0
        return {1: "ALTCTL", 2: "MANUAL", 3: self.fl.rtl_mode, 4: self.fl.land_mode, 5: "LOITER"}.get(
            act, self.fl.fallback_mode)

    # ----------------------------------------------------------------- incoming messages
    def for_me(self, target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, self.cfg.sysid):
            return False
        return target_component is None or target_component in (0, self.cfg.compid)

    def handle(self, msg, now_s: float) -> list:
        """React to one received message; returns the messages to send in reply."""
        t = msg.get_type()
        h = self._handlers.get(t)
        return h(self, msg, now_s) if h else []

    def _on_command_long(self, msg, now_s):
        if not self.for_me(msg.target_system, msg.target_component):
            return []
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        return self._command(msg.command, params, msg, now_s, frame=None)

    def _on_command_int(self, msg, now_s):
        if not self.for_me(msg.target_system, msg.target_component):
            return []
        params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        return self._command(msg.command, params, msg, now_s, frame=msg.frame)

    def _ack(self, command: int, result: int, msg, progress: int = 0) -> mavlink.MAVLink_command_ack_message:
        return mavlink.MAVLink_command_ack_message(command, result, progress, 0, msg.get_srcSystem(),
                                                   msg.get_srcComponent())

    def _command(self, command: int, p: tuple, msg, now_s: float, frame: int | None) -> list:
        self.counters["commands"] += 1
        if command in self.cfg.faults.nak_commands:
            self.counters["naks_withheld"] += 1
            self.events("fault_nak", now_s, command=command_name(command))
            return []  # the fault: as if the command was lost: no ACK, no effect
        handler = self._commands.get(command)
        if handler is None:
            self.counters["unsupported_commands"] += 1
            result, extra = mavlink.MAV_RESULT_UNSUPPORTED, []
        else:
            result, extra = handler(self, p, now_s, frame)
        if command not in QUIET_COMMANDS or result != mavlink.MAV_RESULT_ACCEPTED:
            self.events("command", now_s, command=command_name(command), result=result_name(result, short=True),
                        sender=[msg.get_srcSystem(), msg.get_srcComponent()])
        return [self._ack(command, result, msg), *extra]

    # --- commands: each returns (MAV_RESULT, extra messages)
    def _cmd_arm(self, p, now_s, frame):
        action, force = _int_param(p[0], -1), _int_param(p[1]) == FORCE_DISARM_MAGIC
        if action not in (0, 1):
            return mavlink.MAV_RESULT_DENIED, []  # param1 is 1 (arm) or 0 (disarm), nothing else
        if action == 1:
            if self.armed:
                return mavlink.MAV_RESULT_ACCEPTED, []
            # PX4 refuses TEMPORARILY_REJECTED (a mode that cannot run now), ArduPilot FAILED with
            # a STATUSTEXT, as the real ones do (tests/test_conformance)
            refused = (mavlink.MAV_RESULT_TEMPORARILY_REJECTED if self.fl.is_px4 else mavlink.MAV_RESULT_FAILED)
            if self.mode not in self.fl.armable_modes and not force:
                self.events("arm_refused", now_s, mode=self.mode)
                text = [] if self.fl.is_px4 else [_statustext(mavlink.MAV_SEVERITY_CRITICAL,
                                                              f"Arm: {self.mode} mode not armable")]
                return refused, text
            if self.fl.is_px4 and self.mode == "OFFBOARD" and not self.offboard_signal_ok(now_s) and not force:
                self.events("arm_refused", now_s, mode=self.mode, reason="no offboard signal")
                return refused, []
            self._arm(now_s, reason="command")
            self.on_ground_since_s = now_s
            if self.fl.is_px4 and self.mode == self.fl.takeoff_mode:
                self._start_takeoff(self.params.get("MIS_TAKEOFF_ALT"), now_s)  # armed in Takeoff: it goes
            return mavlink.MAV_RESULT_ACCEPTED, []
        if not self.armed:
            return mavlink.MAV_RESULT_ACCEPTED, []
        if self.in_air and not force:
            return mavlink.MAV_RESULT_DENIED, []
        self._disarm(now_s, reason="command" + (" (forced)" if force else ""))
        return mavlink.MAV_RESULT_ACCEPTED, []

    def _takeoff_altitude(self, p7: float, frame: int | None) -> float:
        """Relative takeoff altitude (m) from param7 as the flavour reads it."""
        if not self.fl.is_px4:
            return p7  # ArduPilot: altitude above home
        if not math.isfinite(p7):
            return self.params.get("MIS_TAKEOFF_ALT")  # what MAVSDK sends to PX4 (NaN)
        if frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            return p7
        # PX4 reads AMSL; (D) a value below home's AMSL altitude is taken as relative, since
        # clients written for ArduPilot send it that way.
        home_amsl = REF_ALT_AMSL_M - self.home[2]
        return p7 - home_amsl if p7 > home_amsl - 1.0 else p7

    def _cmd_takeoff(self, p, now_s, frame):
        if not self.armed:
            if self.fl.is_px4 and not self.in_air:
                # PX4 ACKs it and selects Takeoff; nothing moves until armed (tests/test_conformance)
                self._set_mode(self.fl.takeoff_mode, now_s, reason="takeoff command (disarmed)")
                return mavlink.MAV_RESULT_ACCEPTED, []
            return (mavlink.MAV_RESULT_DENIED if self.fl.is_px4 else mavlink.MAV_RESULT_FAILED), []
        if self.in_air:
            # (D) a no-op, accepted: a client whose first ACK was lost retries while (or after) climbing
            return mavlink.MAV_RESULT_ACCEPTED, []
        if not self.fl.is_px4 and self.mode != "GUIDED":
            return mavlink.MAV_RESULT_DENIED, []  # ArduPilot takes off by command in GUIDED only
        alt = self._takeoff_altitude(p[6], frame)
        if not math.isfinite(alt) or not 0.0 < alt <= MAX_TAKEOFF_ALT_M:
            return mavlink.MAV_RESULT_DENIED, []
        if self.fl.is_px4:
            self._set_mode("TAKEOFF", now_s, reason="takeoff command")
        self._start_takeoff(alt, now_s)
        return mavlink.MAV_RESULT_ACCEPTED, []

    def _cmd_land(self, p, now_s, frame):
        if self.cfg.faults.refuse_modes and self.fl.land_mode in self.cfg.faults.refuse_modes:
            return mavlink.MAV_RESULT_DENIED, []
        self._set_mode(self.fl.land_mode, now_s, reason="land command")
        return mavlink.MAV_RESULT_ACCEPTED, []

    def _cmd_rtl(self, p, now_s, frame):
        self._set_mode(self.fl.rtl_mode, now_s, reason="rtl command")
        return mavlink.MAV_RESULT_ACCEPTED, []

    def request_mode(self, mode: str | None, now_s: float, reason: str) -> int:
        """A mode change asked for by a client: the MAV_RESULT."""
        if mode is None or mode not in self.fl.modes():
            # ArduPilot: FAILED ("No such mode"); PX4 v1.16 ACKs an unknown custom mode ACCEPTED and
            # stays where it is (tests/test_conformance)
            self.events("mode_unknown", now_s)
            return mavlink.MAV_RESULT_ACCEPTED if self.fl.is_px4 else mavlink.MAV_RESULT_FAILED
        if mode in self.cfg.faults.refuse_modes:
            self.events("fault_refuse_mode", now_s, mode=mode)
            return mavlink.MAV_RESULT_DENIED
        if self.fl.is_px4 and mode == "OFFBOARD" and self.armed and not self.offboard_signal_ok(now_s):
            # Disarmed, PX4 lets any mode be selected (arming is then refused where it cannot run).
            self.events("offboard_refused", now_s, reason="no setpoint within COM_OF_LOSS_T",
                        last_setpoint_s=_r(self.last_setpoint_s), com_of_loss_t=self.params.get("COM_OF_LOSS_T"))
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        if mode == self.mode:
            return mavlink.MAV_RESULT_ACCEPTED
        if self.fl.is_px4 and mode == "TAKEOFF":
            if self.armed and not self.in_air:
                self._set_mode(mode, now_s, reason)
                self._start_takeoff(self.params.get("MIS_TAKEOFF_ALT"), now_s)
                return mavlink.MAV_RESULT_ACCEPTED
            if self.in_air:
                return mavlink.MAV_RESULT_DENIED
        self._set_mode(mode, now_s, reason)
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_set_mode(self, p, now_s, frame):
        return self.request_mode(self.fl.decode_do_set_mode(p[0], p[1], p[2]), now_s, "DO_SET_MODE"), []

    def _on_set_mode(self, msg, now_s):
        if msg.target_system != self.cfg.sysid:
            return []
        if msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.request_mode(self.fl.decode_custom(msg.custom_mode), now_s, "SET_MODE")
        return []

    def _cmd_set_message_interval(self, p, now_s, frame):
        msg_id, interval_us = _int_param(p[0], -1), p[1]
        if not math.isfinite(interval_us):
            return mavlink.MAV_RESULT_DENIED, []
        if msg_id not in DEFAULT_RATES_HZ:
            return mavlink.MAV_RESULT_DENIED, []
        if interval_us == 0:
            self.rates_hz[msg_id] = DEFAULT_RATES_HZ[msg_id]
        elif interval_us < 0:
            self.rates_hz[msg_id] = 0.0
        else:
            self.rates_hz[msg_id] = min(1e6 / interval_us, 200.0)  # (D) at most 200 Hz vehicle time
        self.events("message_interval", now_s, msg_id=msg_id, rate_hz=round(self.rates_hz[msg_id], 3))
        return mavlink.MAV_RESULT_ACCEPTED, []

    def _cmd_get_message_interval(self, p, now_s, frame):
        msg_id = _int_param(p[0], -1)
        if not 0 <= msg_id <= 0xFFFF:
            return mavlink.MAV_RESULT_DENIED, []
        rate = self.rates_hz.get(msg_id)
        interval = 0 if rate is None else (-1 if rate <= 0 else round(1e6 / rate))
        return mavlink.MAV_RESULT_ACCEPTED, [mavlink.MAVLink_message_interval_message(msg_id, interval)]

    def _cmd_request_message(self, p, now_s, frame):
        msg = self.build(_int_param(p[0], -1), now_s)
        if msg is None:
            return mavlink.MAV_RESULT_UNSUPPORTED, []
        return mavlink.MAV_RESULT_ACCEPTED, msg if isinstance(msg, list) else [msg]

    def _cmd_request_capabilities(self, p, now_s, frame):
        if p[0] < 0.5:
            return mavlink.MAV_RESULT_ACCEPTED, []
        return mavlink.MAV_RESULT_ACCEPTED, [self.autopilot_version()]

    def _cmd_accept(self, p, now_s, frame):
        return mavlink.MAV_RESULT_ACCEPTED, []

    def _cmd_change_speed(self, p, now_s, frame):
        speed = p[1]
        if not (math.isfinite(speed) and speed > 0):
            return mavlink.MAV_RESULT_ACCEPTED, []  # -1: no change
        self._apply_mission_limits(speed, None)
        return mavlink.MAV_RESULT_ACCEPTED, []

    _commands: ClassVar[dict[int, Callable]] = {
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM: _cmd_arm,
        mavlink.MAV_CMD_NAV_TAKEOFF: _cmd_takeoff,
        mavlink.MAV_CMD_NAV_LAND: _cmd_land,
        mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: _cmd_rtl,
        mavlink.MAV_CMD_DO_SET_MODE: _cmd_set_mode,
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: _cmd_set_message_interval,
        mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: _cmd_get_message_interval,
        mavlink.MAV_CMD_REQUEST_MESSAGE: _cmd_request_message,
        mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _cmd_request_capabilities,
        mavlink.MAV_CMD_DO_CHANGE_SPEED: _cmd_change_speed,
    }

    # --- setpoints
    def _on_set_position_target_local_ned(self, msg, now_s):
        if not self.for_me(msg.target_system, msg.target_component):
            return []
        if msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            self.counters["setpoints_ignored"] += 1
            return []
        mask = msg.type_mask
        pos = vel = None
        if not mask & 0b111:
            pos = [msg.x, msg.y, msg.z]
        if not mask & 0b111000:
            vel = [msg.vx, msg.vy, msg.vz]
        values = (pos or []) + (vel or [])
        if (pos is None and vel is None) or not all(math.isfinite(v) for v in values):
            self.counters["setpoints_ignored"] += 1
            return []
        yaw = None if mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE or not math.isfinite(msg.yaw) else msg.yaw
        if pos is not None and self.mode == self.fl.external_mode and self.rejects_destination(pos[0], pos[1]):
            self.counters["setpoints_ignored"] += 1
            return []
        self.counters["setpoints"] += 1
        # the offboard signal (for the PX4 rule) counts every valid setpoint, in any mode
        self.last_setpoint_s = now_s
        self.last_setpoint_wall_s = self.wall_clock() if self.wall_clock is not None else None
        sp = Setpoint(now_s, pos, vel, yaw)
        if self.fl.is_px4 or self.mode == self.fl.external_mode:
            self.setpoint = sp
            if (self.mode == self.fl.external_mode and not self.fl.is_px4 and self.takeoff_target is not None
                    and self.in_air):
                self.takeoff_target = None  # ArduPilot: a new target ends a GUIDED takeoff
        if yaw is not None and self.mode == self.fl.external_mode:
            self.yaw_rad = yaw
        return []

    # --- parameters
    def _on_param_request_list(self, msg, now_s):
        if not self.for_me(msg.target_system):
            return []
        return [self.params.value_message(n) for n in self.params.names()]

    def _on_param_request_read(self, msg, now_s):
        if not self.for_me(msg.target_system):
            return []
        name = self.params.name_at(msg.param_index) if msg.param_index >= 0 else text_field(msg.param_id, 16)
        if name is None or name not in self.params:
            return []  # as PX4/ArduPilot: no answer for an unknown parameter
        return [self.params.value_message(name)]

    def _on_param_set(self, msg, now_s):
        if not self.for_me(msg.target_system):
            return []
        name = text_field(msg.param_id, 16)
        if name not in self.params:
            self.events("param_unknown", now_s, name=name[:16])
            return []
        value = self.params.decode(name, msg.param_value, msg.param_type)
        if value is not None:
            self.params.set(name, value)
            self.events("param_set", now_s, name=name, value=value)
        return [self.params.value_message(name)]

    # --- misc
    def _on_timesync(self, msg, now_s):
        if msg.tc1 != 0:
            return []
        return [mavlink.MAVLink_timesync_message(int(now_s * 1e9), msg.ts1)]

    _handlers: ClassVar[dict[str, Callable]] = {
        "COMMAND_LONG": _on_command_long,
        "COMMAND_INT": _on_command_int,
        "SET_MODE": _on_set_mode,
        "SET_POSITION_TARGET_LOCAL_NED": _on_set_position_target_local_ned,
        "PARAM_REQUEST_LIST": _on_param_request_list,
        "PARAM_REQUEST_READ": _on_param_request_read,
        "PARAM_SET": _on_param_set,
        "TIMESYNC": _on_timesync,
        **FenceMixin.fence_handlers,  # the mission protocol (the fence; other mission types are empty)
    }


PX4_MANUAL_CONTROL_MODES = frozenset({"POSCTL", "ALTCTL", "MANUAL", "STABILIZED", "ACRO"})


def _statustext(severity: int, text: str):
    return mavlink.MAVLink_statustext_message(severity, text.encode()[:50])


def _r(t: float | None) -> float | None:
    return None if t is None else round(t, 3)


def _int_param(x: float, default: int = 0) -> int:
    """A command parameter as an integer; NaN ("unset", as MAVSDK sends) and inf give ``default``."""
    return int(round(x)) if math.isfinite(x) else default  # noqa: RUF046 - round(float) is int, explicit

