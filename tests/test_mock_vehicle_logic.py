"""The mock vehicle's logic without sockets: vehicle time is passed in, so these are exact."""

from __future__ import annotations

import math

import pytest

from companion.mavlink import mavlink, mavutil
from sim.standins.mock_vehicle.flavours import ARDUPILOT, PX4
from sim.standins.mock_vehicle.kinematics import Kinematics, Limits
from sim.standins.mock_vehicle.params import ParamTable
from sim.standins.mock_vehicle.vehicle import Faults, MockVehicle, VehicleConfig

MASK = 0b110111111000
DT = 0.02


class Src:
    """Enough of a received message's header for the vehicle."""

    def __init__(self, mtype: str, **fields):
        self._type = mtype
        self.__dict__.update(fields)

    def get_type(self):
        return self._type

    def get_srcSystem(self):
        return 245

    def get_srcComponent(self):
        return 190


def cmd(command, *p):
    p = list(p) + [0.0] * (7 - len(p))
    return Src("COMMAND_LONG", target_system=1, target_component=1, command=command, confirmation=0,
               param1=p[0], param2=p[1], param3=p[2], param4=p[3], param5=p[4], param6=p[5], param7=p[6])


def sp(x, y, z, mask=MASK, frame=mavlink.MAV_FRAME_LOCAL_NED):
    return Src("SET_POSITION_TARGET_LOCAL_NED", target_system=1, target_component=1, coordinate_frame=frame,
               type_mask=mask, x=x, y=y, z=z, vx=0.0, vy=0.0, vz=0.0, afx=0.0, afy=0.0, afz=0.0, yaw=0.0,
               yaw_rate=0.0, time_boot_ms=0)


def ack(v, msg, t):
    acks = [r for r in v.handle(msg, t) if r.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1
    return acks[0].result


class Sim:
    """Drive a MockVehicle in vehicle time."""

    def __init__(self, flavour=PX4, **kw):
        self.events = []
        self.v = MockVehicle(VehicleConfig(flavour=flavour, **kw),
                             lambda kind, t, /, **f: self.events.append((kind, t, f)))
        self.t = 0.0

    def run(self, seconds, setpoint=None, rate_hz=20.0):
        next_sp = self.t
        end = self.t + seconds
        while self.t < end - 1e-9:
            if setpoint is not None and self.t >= next_sp - 1e-9:
                self.v.handle(sp(*setpoint), self.t)
                next_sp += 1.0 / rate_hz
            self.t += DT
            self.v.step(DT, self.t)

    def ack(self, msg):
        return ack(self.v, msg, self.t)

    def mode_string(self):
        base, custom = self.v.fl.encode(self.v.mode, self.v.armed)
        hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, self.v.fl.autopilot, base, custom, 0, 3)
        return mavutil.mode_string_v10(hb)


OFFBOARD_P = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mavutil.PX4_CUSTOM_MAIN_MODE_OFFBOARD, 0)
LOITER_P = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mavutil.PX4_CUSTOM_MAIN_MODE_AUTO,
            mavutil.PX4_CUSTOM_SUB_MODE_AUTO_LOITER)


# ------------------------------------------------------------------ kinematics
def test_kinematics_never_teleports_and_respects_limits():
    lim = Limits(max_speed_xy_m_s=8.0, max_accel_xy_m_s2=4.0)
    k = Kinematics(limits=lim)
    k.pos = [0.0, 0.0, -10.0]
    target = [30.0, -20.0, -10.0]
    prev_v = [0.0, 0.0, 0.0]
    max_speed = 0.0
    for _ in range(int(30 / DT)):
        before = list(k.pos)
        k.step(DT, target)
        step_m = math.dist(before, k.pos)
        speed = math.hypot(k.vel[0], k.vel[1])
        accel = math.hypot(k.vel[0] - prev_v[0], k.vel[1] - prev_v[1]) / DT
        assert step_m <= lim.max_speed_xy_m_s * DT + 1e-9
        assert speed <= lim.max_speed_xy_m_s + 1e-9
        assert accel <= lim.max_accel_xy_m_s2 + 1e-6
        max_speed = max(max_speed, speed)
        prev_v = list(k.vel)
    assert math.dist(k.pos, target) < 0.01
    assert max_speed > 7.9  # a 36 m trip reaches full speed


def test_kinematics_travel_time_matches_trapezoid_profile():
    # 10 m at vmax 8, amax 4 is a triangle profile (it never reaches 8 m/s): bang-bang takes
    # 2*sqrt(d/a) = 3.162 s to the target and is within 0.1 m of it sqrt(2*0.1/a) = 0.224 s before,
    # at 2.939 s; the stepped model gets there on the first 20 ms step after that, the 147th.
    d, a, near = 10.0, 4.0, 0.1
    k = Kinematics(limits=Limits(max_speed_xy_m_s=8.0, max_accel_xy_m_s2=a))
    k.pos = [0.0, 0.0, -10.0]
    steps, max_x = 0, 0.0
    while math.dist(k.pos, [d, 0.0, -10.0]) > near and steps < 20 / DT:
        k.step(DT, [d, 0.0, -10.0])
        steps += 1
        max_x = max(max_x, k.pos[0])
    assert steps == math.ceil((2 * math.sqrt(d / a) - math.sqrt(2 * near / a)) / DT)
    for _ in range(200):
        k.step(DT, [10.0, 0.0, -10.0])
        max_x = max(max_x, k.pos[0])
    assert max_x < 10.05  # no overshoot


# ------------------------------------------------------------------ flavours and params
@pytest.mark.parametrize("mode", ["POSCTL", "OFFBOARD", "TAKEOFF", "LOITER", "LAND", "RTL", "MANUAL", "ALTCTL"])
def test_px4_custom_mode_shows_in_mavutil(mode):
    base, custom = PX4.encode(mode, armed=True)
    hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, custom, 4, 3)
    assert mavutil.mode_string_v10(hb) == mode
    assert base & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and base & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert (custom >> 16) & 0xFF == mavutil.px4_map[mode][1]  # main mode in byte 2
    assert (custom >> 24) & 0xFF == mavutil.px4_map[mode][2]  # sub mode in byte 3


@pytest.mark.parametrize("mode,number", [("STABILIZE", 0), ("GUIDED", 4), ("LOITER", 5), ("RTL", 6), ("LAND", 9)])
def test_ardupilot_mode_numbers(mode, number):
    base, custom = ARDUPILOT.encode(mode, armed=False)
    assert custom == number and not base & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                           base, custom, 3, 3)
    assert mavutil.mode_string_v10(hb) == mode


def test_params_px4_int_bytewise_roundtrip():
    t = ParamTable({"A": (7, mavlink.MAV_PARAM_TYPE_INT32), "F": (1.5, mavlink.MAV_PARAM_TYPE_REAL32)}, bytewise=True)
    wire = t.encode("A")
    assert wire != 7.0  # bits, not value
    assert t.decode("A", wire, mavlink.MAV_PARAM_TYPE_INT32) == 7
    assert t.encode("F") == 1.5
    c = ParamTable({"A": (7, mavlink.MAV_PARAM_TYPE_INT16)}, bytewise=False)
    assert c.encode("A") == 7.0
    assert c.decode("A", float("nan"), mavlink.MAV_PARAM_TYPE_INT16) is None


# ------------------------------------------------------------------ PX4 rules
def _px4_in_air(s: Sim):
    assert s.ack(cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)) == mavlink.MAV_RESULT_ACCEPTED
    assert s.ack(cmd(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"),
                     float("nan"))) == mavlink.MAV_RESULT_ACCEPTED
    assert s.mode_string() == "TAKEOFF"
    s.run(5.0)
    assert s.mode_string() == "LOITER"
    assert s.v.kin.pos[2] == pytest.approx(-2.5, abs=0.25)  # MIS_TAKEOFF_ALT


def test_px4_offboard_refused_without_setpoint_then_accepted_after_one():
    """PX4's offboardCheck.cpp: the offboard signal is there once a setpoint is recent (within
    COM_OF_LOSS_T); no stream length or rate is required (MAVSDK: one setpoint, then start)."""
    s = Sim()
    _px4_in_air(s)
    assert s.ack(cmd(mavlink.MAV_CMD_DO_SET_MODE, *OFFBOARD_P)) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    s.run(DT, setpoint=(5, 0, -5))  # one setpoint
    assert s.ack(cmd(mavlink.MAV_CMD_DO_SET_MODE, *OFFBOARD_P)) == mavlink.MAV_RESULT_ACCEPTED
    assert s.mode_string() == "OFFBOARD"
    s.run(8.0, setpoint=(5, 0, -5))
    assert s.v.kin.pos == pytest.approx([5, 0, -5], abs=0.05)


def test_px4_offboard_refused_once_the_last_setpoint_is_older_than_com_of_loss_t():
    s = Sim()
    _px4_in_air(s)
    s.run(DT, setpoint=(5, 0, -5))
    s.run(0.9)  # 0.9 s < COM_OF_LOSS_T (1 s): still recent
    assert s.v.offboard_signal_ok(s.t)
    s.run(0.2)
    assert s.ack(cmd(mavlink.MAV_CMD_DO_SET_MODE, *OFFBOARD_P)) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert s.mode_string() == "LOITER"


def test_px4_disarmed_any_mode_selectable_but_arming_refused_without_offboard_signal():
    s = Sim()
    assert s.ack(cmd(mavlink.MAV_CMD_DO_SET_MODE, *OFFBOARD_P)) == mavlink.MAV_RESULT_ACCEPTED
    s.run(2.0)
    assert s.mode_string() == "OFFBOARD"  # no failsafe while disarmed
    assert s.ack(cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert not s.v.armed


def test_px4_offboard_loss_falls_back_to_posctl_after_com_of_loss_t():
    s = Sim()
    _px4_in_air(s)
    s.run(1.5, setpoint=(5, 0, -5))
    assert s.ack(cmd(mavlink.MAV_CMD_DO_SET_MODE, *OFFBOARD_P)) == mavlink.MAV_RESULT_ACCEPTED
    s.run(2.0, setpoint=(5, 0, -5))
    t_last = s.v.last_setpoint_s
    s.run(0.9)  # silent, but less than COM_OF_LOSS_T = 1 s
    assert s.mode_string() == "OFFBOARD"
    s.run(0.2)
    assert s.mode_string() == "POSCTL"
    lost = [e for e in s.events if e[0] == "offboard_lost"]
    # the first 20 ms step with the last setpoint more than COM_OF_LOSS_T = 1 s ago (at 1 s it is still recent)
    assert len(lost) == 1 and lost[0][1] - t_last == pytest.approx(1.0 + DT)
    pos = list(s.v.kin.pos)
    s.run(3.0)  # Position mode with no RC cannot run: PX4 descends where it is (MPC_LAND_SPEED)
    assert math.hypot(pos[0] - s.v.kin.pos[0], pos[1] - s.v.kin.pos[1]) < 0.1
    assert s.v.kin.pos[2] - pos[2] == pytest.approx(3.0 * 0.7, abs=0.4)
    s.run(10.0)
    assert not s.v.armed and s.v.kin.on_ground  # landed, then auto-disarmed (COM_DISARM_LAND)


def test_px4_position_mode_holds_with_a_pilot_on_the_sticks():
    s = Sim()
    _px4_in_air(s)
    s.v.pilot_set_mode("POSCTL", s.t)  # the override fault: a pilot, so manual control
    pos = list(s.v.kin.pos)
    s.run(3.0)
    assert math.dist(pos, s.v.kin.pos) < 0.1 and s.v.armed


def test_px4_com_of_loss_t_param_is_honoured():
    s = Sim()
    s.v.handle(Src("PARAM_SET", target_system=1, target_component=1, param_id=b"COM_OF_LOSS_T",
                   param_value=3.0, param_type=mavlink.MAV_PARAM_TYPE_REAL32), 0.0)
    _px4_in_air(s)
    s.run(1.5, setpoint=(0, 0, -3))
    assert s.ack(cmd(mavlink.MAV_CMD_DO_SET_MODE, *OFFBOARD_P)) == mavlink.MAV_RESULT_ACCEPTED
    s.run(2.5)
    assert s.mode_string() == "OFFBOARD"
    s.run(0.6)
    assert s.mode_string() == "POSCTL"


def test_px4_setpoints_ignored_outside_offboard_and_takeoff_needs_arming():
    s = Sim()
    # disarmed: PX4 ACKs the takeoff and selects Takeoff, nothing moves (tests/test_conformance)
    assert s.ack(cmd(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5)) == mavlink.MAV_RESULT_ACCEPTED
    s.run(2.0)
    assert s.mode_string() == "TAKEOFF" and s.v.kin.on_ground and not s.v.armed
    assert s.ack(cmd(mavlink.MAV_CMD_DO_SET_MODE, *LOITER_P)) == mavlink.MAV_RESULT_ACCEPTED
    _px4_in_air(s)
    s.run(3.0, setpoint=(20, 0, -5))
    assert abs(s.v.kin.pos[0]) < 0.01  # LOITER: the stream is only recorded


def test_px4_lands_and_auto_disarms():
    s = Sim()
    _px4_in_air(s)
    assert s.ack(cmd(mavlink.MAV_CMD_NAV_LAND)) == mavlink.MAV_RESULT_ACCEPTED
    assert s.v.landed_state() == mavlink.MAV_LANDED_STATE_LANDING
    s.run(1.5)
    assert s.v.kin.vel[2] == pytest.approx(0.7, abs=0.01)  # MPC_LAND_SPEED
    s.run(6.5)
    assert s.v.kin.pos[2] == 0.0 and not s.v.armed
    assert s.v.landed_state() == mavlink.MAV_LANDED_STATE_ON_GROUND


def test_px4_preflight_auto_disarm_and_disarm_refused_in_air():
    s = Sim()
    assert s.ack(cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)) == mavlink.MAV_RESULT_ACCEPTED
    s.run(10.5)
    assert not s.v.armed  # COM_DISARM_PRFLT
    _px4_in_air(s)
    assert s.ack(cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)) == mavlink.MAV_RESULT_DENIED
    assert s.ack(cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)) == mavlink.MAV_RESULT_ACCEPTED
    s.run(3.0)
    assert s.v.kin.pos[2] == 0.0  # fell


def test_unknown_command_unsupported_and_nak_fault():
    s = Sim()
    assert s.ack(cmd(mavlink.MAV_CMD_DO_DIGICAM_CONTROL)) == mavlink.MAV_RESULT_UNSUPPORTED
    s2 = Sim(faults=Faults(nak_commands=frozenset({mavlink.MAV_CMD_COMPONENT_ARM_DISARM})))
    assert s2.v.handle(cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1), 0.0) == []
    assert not s2.v.armed


def test_refuse_mode_fault():
    s = Sim(flavour=ARDUPILOT, faults=Faults(refuse_modes=frozenset({"GUIDED"})))
    assert s.ack(cmd(mavlink.MAV_CMD_DO_SET_MODE, 1, 4)) == mavlink.MAV_RESULT_DENIED
    assert s.ack(cmd(mavlink.MAV_CMD_DO_SET_MODE, 1, 5)) == mavlink.MAV_RESULT_ACCEPTED
    assert s.mode_string() == "LOITER"


# ------------------------------------------------------------------ ArduPilot
def test_ardupilot_guided_takeoff_and_local_setpoint():
    s = Sim(flavour=ARDUPILOT, home_ned_m=(3.0, 4.0))
    assert s.mode_string() == "STABILIZE"
    assert s.ack(cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)) == mavlink.MAV_RESULT_ACCEPTED
    # takeoff by command only in GUIDED
    assert s.ack(cmd(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10)) == mavlink.MAV_RESULT_DENIED
    assert s.ack(cmd(mavlink.MAV_CMD_DO_SET_MODE, 1, 4)) == mavlink.MAV_RESULT_ACCEPTED
    assert s.ack(cmd(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10)) == mavlink.MAV_RESULT_ACCEPTED
    s.run(6.0)
    assert s.v.kin.pos == pytest.approx([3.0, 4.0, -10.0], abs=0.25)
    assert s.mode_string() == "GUIDED"
    s.v.handle(sp(20.0, 10.0, -11.0), s.t)  # one target is enough in GUIDED (no stream rule)
    s.run(10.0)
    assert s.v.kin.pos == pytest.approx([20.0, 10.0, -11.0], abs=0.05)


def test_ardupilot_override_to_loiter_holds():
    s = Sim(flavour=ARDUPILOT)
    s.ack(cmd(mavlink.MAV_CMD_DO_SET_MODE, 1, 4))
    s.ack(cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    s.ack(cmd(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5))
    s.run(4.0)
    s.v.handle(sp(30.0, 0.0, -5.0), s.t)
    s.run(2.0)
    s.v.pilot_set_mode("LOITER", s.t)
    x = s.v.kin.pos[0]
    s.run(5.0)
    assert s.mode_string() == "LOITER"
    assert s.v.kin.pos[0] < x + 10.0  # brakes and holds instead of going on to 30 m
    assert any(e[0] == "mode" and e[2]["reason"] == "pilot" for e in s.events)


def test_nan_and_garbage_values_do_not_crash():
    s = Sim()
    nan = float("nan")
    for c in (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
              mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_NAV_TAKEOFF):
        s.v.handle(cmd(c, nan, nan, nan, nan, nan, nan, nan), 0.0)
    s.v.handle(sp(nan, 1.0, 2.0), 0.0)
    assert s.v.counters["setpoints_ignored"] == 1


def test_offboard_loss_waits_the_wall_clock_floor():
    wall = [100.0]
    s = Sim(loss_wall_floor_s=0.2)
    s.v.wall_clock = lambda: wall[0]
    _px4_in_air(s)
    s.run(1.5, setpoint=(0, 0, -3))
    assert s.ack(cmd(mavlink.MAV_CMD_DO_SET_MODE, *OFFBOARD_P)) == mavlink.MAV_RESULT_ACCEPTED
    s.run(3.0)  # 3 vehicle s without setpoints, but no wall time passed (a client paused at speed-up 100)
    assert s.mode_string() == "OFFBOARD"
    wall[0] += 0.25
    s.run(0.1)
    assert s.mode_string() == "POSCTL"


def test_preflight_auto_disarm_waits_ten_wall_floors():
    wall = [0.0]
    s = Sim(loss_wall_floor_s=0.2)
    s.v.wall_clock = lambda: wall[0]
    assert s.ack(cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)) == mavlink.MAV_RESULT_ACCEPTED
    s.run(20.0)  # 20 vehicle s but no wall time: a client at speed-up 100 waiting to retry
    assert s.v.armed
    wall[0] += 2.0
    s.run(0.1)
    assert not s.v.armed


def test_takeoff_retry_in_air_is_accepted_noop():
    s = Sim()
    _px4_in_air(s)
    z = s.v.kin.pos[2]
    assert s.ack(cmd(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 20.0)) == mavlink.MAV_RESULT_ACCEPTED
    s.run(2.0)
    assert s.v.kin.pos[2] == pytest.approx(z, abs=0.01) and s.mode_string() == "LOITER"


def test_velocity_setpoint_in_offboard():
    s = Sim()
    _px4_in_air(s)
    vel_mask = 0b110111000111  # velocity only
    msg = sp(0, 0, 0, mask=vel_mask)
    msg.vx, msg.vy, msg.vz = 2.0, -1.0, 0.0

    def run_vel(seconds):
        end = s.t + seconds
        while s.t < end:
            s.v.handle(msg, s.t)
            for _ in range(5):
                s.t += DT
                s.v.step(DT, s.t)
    run_vel(1.5)
    assert s.ack(cmd(mavlink.MAV_CMD_DO_SET_MODE, *OFFBOARD_P)) == mavlink.MAV_RESULT_ACCEPTED
    x0 = s.v.kin.pos[0]
    run_vel(3.0)
    assert s.v.kin.vel[:2] == pytest.approx([2.0, -1.0], abs=0.01)
    assert s.v.kin.pos[0] - x0 == pytest.approx(2.0 * 3.0, abs=0.6)  # accelerates, then 2 m/s
