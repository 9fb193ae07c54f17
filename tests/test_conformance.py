"""One conformance suite, four targets: the mock vehicle (PX4 and ArduPilot flavours), PX4 SIH and
ArduCopter SITL run the very same test functions. What each asserts is the real autopilot's
behaviour (PX4 v1.16 SIH, ArduCopter 4.7-dev SITL, observed; PX4's rules read from its source), so
a difference between the mock and the real thing fails here.

Deliberate differences (docs/mock-vehicle.md, "Conformance"), each tested as such:
- ``MOCK_TRACKS_PERFECTLY``: the mock flies its kinematic model exactly onto a position setpoint
  (hover error ~0); PX4 SIH hovers ~0.3-0.4 m off, ArduCopter ~0.02 m.
- ``MOCK_TIMEOUTS_AT_1X``: a PX4 SITL started with a speed factor S scales COM_OF_LOSS_T (and the
  other loss timeouts) by S so they stay the same in wall time; the mock keeps PX4's stock values at
  any speed-up. The tests read COM_OF_LOSS_T from the target.

SITL targets are marked ``sitl`` and skip (never pass) where ../shared/sitl is missing.
"""

from __future__ import annotations

import math

import pytest
from conformance_support import TARGETS, ClientLink, Target, VClient, make_target
from polling import wait_until

from companion.mavlink import mavlink
from tests.sitl_support import require_sitl

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
FAILED = mavlink.MAV_RESULT_FAILED
ALT_M = 8.0
HOP = (10.0, 0.0, -ALT_M)
# Median horizontal hover error at a position setpoint, upper bound per target (measured: mock 0,
# ArduCopter 0.02 m, PX4 SIH 0.3-0.4 m).
HOVER_ERR_MAX_M = {"mock-px4": 0.02, "mock-ardupilot": 0.02, "px4-sih": 1.0, "arducopter-sitl": 0.2}
MOCK_TRACKS_PERFECTLY = "the mock flies its kinematic model exactly; real autopilots hover off the setpoint"


def _param_list(names):
    return [pytest.param(n, marks=[pytest.mark.sitl] if not n.startswith("mock-") else [], id=n) for n in names]


@pytest.fixture(params=_param_list(TARGETS))
def target(request):
    name = request.param
    if not name.startswith("mock-"):
        require_sitl("px4" if name == "px4-sih" else "ardupilot")
    t = make_target(name).start()
    clients: list[VClient] = []
    t.clients = clients
    try:
        yield t
    finally:
        for c in clients:
            c.close()
        t.stop()


def connect(t: Target, link: int = 0) -> VClient:
    c = t.client(link)
    t.clients.append(c)
    c.connect()
    return c


def px4(c: VClient) -> bool:
    return c.flavour == "px4"


def guided(c: VClient) -> str:
    return "OFFBOARD" if px4(c) else "GUIDED"


def hold_mode(c: VClient) -> str:
    return "AUTO.LOITER" if px4(c) else "LOITER"


def airborne(c: VClient) -> None:
    """Arm and take off to ALT_M; ends hovering (PX4 in AUTO.LOITER, ArduCopter in GUIDED)."""
    if px4(c):
        assert c.set_param("MIS_TAKEOFF_ALT", ALT_M, mavlink.MAV_PARAM_TYPE_REAL32) is not None
    else:
        assert c.set_mode("GUIDED").result == ACCEPTED
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ACCEPTED, c.diagnostics()
    assert c.wait(lambda: c.armed, 3.0), c.diagnostics()
    # PX4 SIH's local z drifts up to ~1 m on the ground: the takeoff altitude is relative to it
    c.ground_z = c.pos.z
    alt = float("nan") if px4(c) else ALT_M
    ack = c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"), alt)
    assert ack is not None and ack.result == ACCEPTED, c.diagnostics()
    assert c.wait(lambda: c.ground_z - c.pos.z > ALT_M - 0.5, 40.0), c.diagnostics()
    assert c.wait(lambda: abs(c.pos.vz) < 0.3 and (not px4(c) or c.mode_is("AUTO.LOITER")), 15.0), c.diagnostics()


def fly_to_hop(c: VClient) -> float:
    """In OFFBOARD/GUIDED, stream HOP until within 1 m; the vehicle seconds it took."""
    c.stream(HOP)
    if px4(c):
        c.run_for(0.3)
    assert c.set_mode(guided(c)).result == ACCEPTED, c.diagnostics()
    v0 = c.now_v()
    assert c.wait(lambda: c.mode_is(guided(c)), 3.0), c.diagnostics()
    assert c.wait(lambda: c.horizontal_error(HOP) < 1.0 and abs(c.pos.z - HOP[2]) < 1.0, 30.0), c.diagnostics()
    return c.now_v() - v0


def com_of_loss_t(c: VClient) -> float:
    m = c.param("COM_OF_LOSS_T")
    assert m is not None
    return float(m.param_value)


# ---------------------------------------------------------------- identity


def test_heartbeat(target):
    c = connect(target)
    hb = c.hb
    assert hb.get_srcSystem() == target.sysid and hb.get_srcComponent() == 1
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert hb.autopilot == (mavlink.MAV_AUTOPILOT_PX4 if px4(c) else mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert hb.mavlink_version == 3 and hb.system_status == mavlink.MAV_STATE_STANDBY and not c.armed
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    # Booted and ready: PX4 in Hold (AUTO.LOITER), ArduCopter in STABILIZE.
    assert c.mode_is("AUTO.LOITER" if px4(c) else "STABILIZE"), c.mode_name()
    n0, v0 = c.hb_count, c.now_v()
    c.run_for(6.0)
    rate = (c.hb_count - n0) / (c.now_v() - v0)
    assert 0.7 <= rate <= 1.4, f"HEARTBEAT at {rate:.2f} Hz of vehicle time"


def test_autopilot_version(target):
    c = connect(target)
    n = c.counts.get("AUTOPILOT_VERSION", 0)
    ack = c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack is not None and ack.result == ACCEPTED
    c.wait(lambda: c.counts.get("AUTOPILOT_VERSION", 0) > n, 3.0)
    av = c.conn.messages.get("AUTOPILOT_VERSION")
    assert av is not None
    caps = av.capabilities
    for cap in (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2, mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
                mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT):
        assert caps & cap, f"capability {cap:#x} missing from {caps:#x}"
    major = av.flight_sw_version >> 24
    assert major == (1 if px4(c) else 4)


# ---------------------------------------------------------------- parameters and message rates

# name -> (stock default, MAV_PARAM_TYPE) as the real autopilots report them
PARAMS = {
    "px4": {"MPC_XY_VEL_MAX": (12.0, mavlink.MAV_PARAM_TYPE_REAL32),
            "MPC_ACC_HOR_MAX": (5.0, mavlink.MAV_PARAM_TYPE_REAL32),
            "MPC_LAND_SPEED": (0.7, mavlink.MAV_PARAM_TYPE_REAL32), "COM_OBL_RC_ACT": (0, mavlink.MAV_PARAM_TYPE_INT32),
            "NAV_DLL_ACT": (0, mavlink.MAV_PARAM_TYPE_INT32), "COM_DISARM_LAND": (2.0, mavlink.MAV_PARAM_TYPE_REAL32)},
    "ardupilot": {"WPNAV_SPEED": (1000.0, mavlink.MAV_PARAM_TYPE_REAL32),
                  "WPNAV_ACCEL": (250.0, mavlink.MAV_PARAM_TYPE_REAL32),
                  "WPNAV_SPEED_DN": (150.0, mavlink.MAV_PARAM_TYPE_REAL32),
                  "LAND_SPEED": (50.0, mavlink.MAV_PARAM_TYPE_INT16),
                  "FS_GCS_ENABLE": (0, mavlink.MAV_PARAM_TYPE_INT8),
                  "DISARM_DELAY": (10, mavlink.MAV_PARAM_TYPE_INT8)},
}


def _value(m) -> float:
    """PARAM_VALUE's value; PX4 sends integers bytewise (the int's bits in the float field)."""
    import struct

    if m.param_type in (mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_UINT32) and abs(m.param_value) < 1e-30:
        return float(struct.unpack("<i", struct.pack("<f", m.param_value))[0])
    return float(m.param_value)


def test_parameter_read_and_set(target):
    c = connect(target)
    for name, (default, ptype) in PARAMS[c.flavour].items():
        m = c.param(name)
        assert m is not None, f"no PARAM_VALUE for {name}"
        assert m.param_type == ptype, f"{name}: type {m.param_type}, expected {ptype}"
        assert _value(m) == pytest.approx(default, abs=1e-4), f"{name} = {_value(m)}"
    name = "MPC_XY_VEL_MAX" if px4(c) else "WPNAV_SPEED"
    new = 7.5 if px4(c) else 750.0
    echo = c.set_param(name, new, mavlink.MAV_PARAM_TYPE_REAL32)
    assert echo is not None and echo.param_value == pytest.approx(new)
    assert c.param(name).param_value == pytest.approx(new)
    assert c.param("TUAV_NO_SUCH", vehicle_s=1.0) is None  # unknown names get no answer at all


def _rate_hz(times: list[float]) -> float:
    return (len(times) - 1) / (times[-1] - times[0]) if len(times) > 2 and times[-1] > times[0] else 0.0


def test_message_interval_is_per_link(target):
    a, b = connect(target, 0), connect(target, 1)
    lpos = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    assert a.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, lpos, 1e6 / 4.0).result == ACCEPTED
    assert b.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, lpos, 1e6 / 20.0).result == ACCEPTED
    for c in (a, b):
        c.record.add("LOCAL_POSITION_NED")
        c.times.clear()
    v0 = a.now_v()
    while a.now_v() - v0 < 6.0:
        a.spin(0.002)
        b.spin(0.002)
    ra, rb = _rate_hz(a.times["LOCAL_POSITION_NED"][2:]), _rate_hz(b.times["LOCAL_POSITION_NED"][2:])
    assert 3.0 <= ra <= 5.5, f"link 0 asked 4 Hz, got {ra:.2f} Hz (link 1: {rb:.2f} Hz)"
    assert 15.0 <= rb <= 25.0, f"link 1 asked 20 Hz, got {rb:.2f} Hz (link 0: {ra:.2f} Hz)"


# ---------------------------------------------------------------- modes and arming


def test_mode_changes_and_their_acks(target):
    c = connect(target)
    other = "POSCTL" if px4(c) else "LOITER"
    assert c.set_mode(other).result == ACCEPTED
    assert c.wait(lambda: c.mode_is(other), 3.0), c.mode_name()
    assert c.set_mode(guided(c)).result == ACCEPTED  # on the ground, disarmed: selectable (PX4 too)
    assert c.wait(lambda: c.mode_is(guided(c)), 3.0), c.mode_name()
    # A custom mode that does not exist: ArduPilot says FAILED; PX4 v1.16 ACKs it ACCEPTED and
    # stays where it is (its commander finds no navigation state to change to).
    ack = c.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 99, 0)
    assert ack is not None and ack.result == (ACCEPTED if px4(c) else FAILED)
    c.run_for(2.0)
    assert c.mode_is(guided(c)), c.mode_name()


def test_arming_accepted_and_refused(target):
    c = connect(target)
    land = "AUTO.LAND" if px4(c) else "LAND"
    assert c.set_mode(land).result == ACCEPTED
    assert c.wait(lambda: c.mode_is(land), 3.0)
    ack = c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack is not None and ack.result == (TEMP_REJECTED if px4(c) else FAILED)
    if not px4(c):
        assert c.wait(lambda: any("not armable" in t for t in c.texts), 2.0), c.texts
    c.run_for(1.5)
    assert not c.armed
    armable = "AUTO.LOITER" if px4(c) else "GUIDED"
    assert c.set_mode(armable).result == ACCEPTED
    assert c.wait(lambda: c.mode_is(armable), 3.0)
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ACCEPTED
    assert c.wait(lambda: c.armed, 3.0)
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == ACCEPTED
    assert c.wait(lambda: not c.armed, 3.0)
    # armed and left on the ground: both disarm by themselves (PX4 COM_DISARM_PRFLT 10 s,
    # ArduCopter DISARM_DELAY 10 s)
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ACCEPTED
    assert c.wait(lambda: c.armed, 3.0)
    v0 = c.now_v()
    assert c.wait(lambda: not c.armed, 20.0), c.diagnostics()
    assert 8.0 <= c.now_v() - v0 <= 16.0, f"auto-disarm after {c.now_v() - v0:.1f} s"


def test_takeoff(target):
    c = connect(target)
    ack = c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"),
                    float("nan") if px4(c) else ALT_M)
    # Disarmed: ArduCopter refuses; PX4 ACKs it ACCEPTED, selects AUTO.TAKEOFF, and nothing moves.
    assert ack is not None and ack.result == (ACCEPTED if px4(c) else FAILED), ack
    c.run_for(3.0)
    assert not c.armed and c.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND, c.diagnostics()
    assert c.mode_is("AUTO.TAKEOFF" if px4(c) else "STABILIZE"), c.diagnostics()
    if px4(c) and not c.mode_is("AUTO.LOITER"):
        assert c.set_mode("AUTO.LOITER").result == ACCEPTED
        assert c.wait(lambda: c.mode_is("AUTO.LOITER"), 3.0)
    airborne(c)
    assert c.wait(lambda: c.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR, 5.0), c.diagnostics()
    assert c.pos.z - c.ground_z == pytest.approx(-ALT_M, abs=0.6)
    assert c.mode_is("AUTO.LOITER" if px4(c) else "GUIDED"), c.mode_name()


# ---------------------------------------------------------------- OFFBOARD / GUIDED


def test_offboard_guided_acceptance(target):
    c = connect(target)
    airborne(c)
    if not px4(c):
        assert c.set_mode("LOITER").result == ACCEPTED
        assert c.wait(lambda: c.mode_is("LOITER"), 3.0)
        assert c.set_mode("GUIDED").result == ACCEPTED  # GUIDED needs no setpoint first
        assert c.wait(lambda: c.mode_is("GUIDED"), 3.0)
        return
    loss_t = com_of_loss_t(c)
    # No setpoint yet: refused, stays in Hold.
    assert c.set_mode("OFFBOARD").result == TEMP_REJECTED
    c.run_for(1.5)
    assert c.mode_is("AUTO.LOITER")
    # One setpoint, then the switch at once: accepted (the offboard signal is recent, within
    # COM_OF_LOSS_T: PX4's offboardCheck.cpp; no stream length is required).
    c.send_setpoint(*c_pos(c))
    assert c.set_mode("OFFBOARD").result == ACCEPTED
    c.stream(c_pos(c))
    assert c.wait(lambda: c.mode_is("OFFBOARD"), 3.0), c.diagnostics()
    assert c.set_mode("AUTO.LOITER").result == ACCEPTED
    c.stream(None)
    assert c.wait(lambda: c.mode_is("AUTO.LOITER"), 3.0)
    # The last setpoint older than COM_OF_LOSS_T: refused again.
    c.send_setpoint(*c_pos(c))
    c.run_for(loss_t + 1.0)
    assert c.set_mode("OFFBOARD").result == TEMP_REJECTED
    c.run_for(1.5)
    assert c.mode_is("AUTO.LOITER")


def c_pos(c: VClient) -> tuple[float, float, float]:
    return (c.pos.x, c.pos.y, -ALT_M)


@pytest.fixture(params=_param_list(["mock-px4", "px4-sih"]))
def px4_target(request):
    name = request.param
    if name == "px4-sih":
        require_sitl("px4")
    t = make_target(name).start()
    try:
        yield t
    finally:
        t.stop()


def test_mavsdk_one_setpoint_then_start(px4_target):
    """MAVSDK's documented offboard example: one set_position_ned, then offboard.start() at once."""
    mavsdk = pytest.importorskip("mavsdk")
    from mavsdk import ComponentType, Configuration
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Offboard, PositionNedYaw
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    def flow() -> str:
        m = mavsdk.Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
        try:
            assert m.add_any_connection(px4_target.url(0).replace("udpin:", "udpin://")).name == "SUCCESS"
            system = m.first_autopilot(10.0)
            assert system is not None, "MAVSDK saw no autopilot"
            action, telemetry, offboard = Action(system), Telemetry(system), Offboard(system)
            wait_until(telemetry.health_all_ok, 20.0, "MAVSDK to report all health checks ok", 0.05)
            action.set_takeoff_altitude(ALT_M)
            action.arm()
            action.takeoff()
            wait_until(lambda: telemetry.position_velocity_ned().position.down_m < -(ALT_M - 0.5), 30.0,
                       "the takeoff to reach its altitude", 0.05)
            wait_until(lambda: telemetry.flight_mode() == FlightMode.HOLD, 10.0, "HOLD after the takeoff", 0.05)
            offboard.set_position_ned(PositionNedYaw(HOP[0], HOP[1], HOP[2], 0.0))
            offboard.start()  # at once: no stream before it
            wait_until(lambda: telemetry.flight_mode() == FlightMode.OFFBOARD, 5.0, "OFFBOARD after offboard.start()",
                       0.05)

            def reached():
                p = telemetry.position_velocity_ned().position
                return math.hypot(p.north_m - HOP[0], p.east_m - HOP[1]) < 1.0 and abs(p.down_m - HOP[2]) < 1.0
            wait_until(reached, 30.0, f"the vehicle to reach {HOP}", 0.05)
            return telemetry.flight_mode() == FlightMode.OFFBOARD
        finally:
            m.destroy()

    assert px4_target.in_ns(flow)


# ---------------------------------------------------------------- flying


def test_position_setpoint_tracking(target):
    c = connect(target)
    airborne(c)
    hop_s = fly_to_hop(c)
    assert hop_s < 15.0, f"a 10 m hop took {hop_s:.1f} s"
    c.run_for(3.0)  # settle (ArduCopter overshoots ~0.35 m)
    errs = []
    v0 = c.now_v()
    while c.now_v() - v0 < 5.0:
        c.spin()
        errs.append(c.horizontal_error(HOP))
    errs.sort()
    median = errs[len(errs) // 2]
    assert median <= HOVER_ERR_MAX_M[target.name], f"median hover error {median:.3f} m"
    if target.is_mock:
        assert median < 0.01, MOCK_TRACKS_PERFECTLY  # the deliberate difference, as such


def test_setpoint_loss(target):
    """The setpoints stop, the link (HEARTBEATs) stays. PX4: after COM_OF_LOSS_T the offboard
    failsafe switches to Position (COM_OBL_RC_ACT 0); with no RC that mode cannot run, so the
    vehicle descends, lands and disarms. ArduCopter: GUIDED holds the last position target."""
    c = connect(target)
    loss_t = com_of_loss_t(c) if px4(c) else None
    airborne(c)
    fly_to_hop(c)
    c.run_for(2.0)
    c.stream(None)
    _after_companion_stopped(c, loss_t)


def test_setpoint_loss_with_hold_fallback(target):
    """What the companion's pre-flight check asks for on PX4 (companion/failsafe_params.py):
    COM_OBL_RC_ACT 5, so the offboard-loss fallback is Hold, which needs no pilot: the vehicle
    waits where it was, and a restarted companion can take it up again. ArduCopter needs nothing."""
    c = connect(target)
    if px4(c):
        from companion import autopilot_params
        m = c.set_param("COM_OBL_RC_ACT", autopilot_params.encode("px4", 5, mavlink.MAV_PARAM_TYPE_INT32),
                        mavlink.MAV_PARAM_TYPE_INT32)
        assert m is not None and autopilot_params.decode("px4", m.param_value, m.param_type) == 5
    loss_t = com_of_loss_t(c) if px4(c) else 0.0
    airborne(c)
    fly_to_hop(c)
    c.run_for(2.0)
    c.stream(None)
    c.run_for(loss_t + 12.0)
    assert c.armed and c.mode_is("AUTO.LOITER" if px4(c) else "GUIDED"), c.diagnostics()
    assert c.horizontal_error(HOP) < 1.5 and abs(c.pos.z - HOP[2]) < 1.0, c.diagnostics()


def test_companion_death(target):
    """The companion's process dies: setpoints, HEARTBEATs and (ArduPilot TCP) its connection end.
    A second client watches. PX4: as for setpoint loss (NAV_DLL_ACT 0: no data-link failsafe);
    ArduCopter with FS_GCS_ENABLE 0: armed in GUIDED, holding the last position."""
    c = connect(target)
    watcher = connect(target, 1)
    c.also.append(watcher)
    loss_t = com_of_loss_t(c) if px4(c) else None
    airborne(c)
    fly_to_hop(c)
    c.run_for(2.0)
    c.close()
    target.clients.remove(c)
    _after_companion_stopped(watcher, loss_t)


def _after_companion_stopped(c: VClient, loss_t: float | None) -> None:
    v_stop = c.now_v()
    if not px4(c):
        c.run_for(15.0)
        assert c.armed and c.mode_is("GUIDED"), c.diagnostics()
        assert c.horizontal_error(HOP) < 1.0 and abs(c.pos.z - HOP[2]) < 1.0, c.diagnostics()
        return
    assert c.wait(lambda: not c.mode_is("OFFBOARD"), loss_t + 4.0), c.diagnostics()
    fell_back_after = c.now_v() - v_stop
    assert loss_t - 0.5 <= fell_back_after <= loss_t + 3.0, f"fallback after {fell_back_after:.1f} s"
    assert c.mode_is("POSCTL"), c.diagnostics()
    z0 = c.pos.z
    assert c.wait(lambda: c.pos.z > z0 + 1.5, 10.0), f"not descending: {c.diagnostics()}"
    assert c.wait(lambda: not c.armed, 40.0), f"not landed and disarmed: {c.diagnostics()}"
    assert c.wait(lambda: c.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND, 3.0), c.diagnostics()


def test_land_and_disarm(target):
    c = connect(target)
    airborne(c)
    fly_to_hop(c)
    if px4(c):
        ack = c.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan"))
    else:
        ack = c.set_mode("LAND")
    assert ack is not None and ack.result == ACCEPTED
    c.stream(None)
    assert c.wait(lambda: c.mode_is("AUTO.LAND" if px4(c) else "LAND"), 3.0), c.diagnostics()
    assert c.wait(lambda: c.landed_state == mavlink.MAV_LANDED_STATE_LANDING, 5.0), c.diagnostics()
    v0 = c.now_v()
    assert c.wait(lambda: not c.armed, 60.0), c.diagnostics()
    took = c.now_v() - v0
    assert c.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND or c.wait(
        lambda: c.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND, 3.0), c.diagnostics()
    assert c.horizontal_error(HOP) < 1.5, c.diagnostics()  # (z: PX4 SIH's drifts ~1 m on the ground)
    # from 8 m: PX4 at MPC_LAND_SPEED 0.7 m/s, ArduCopter at 1.5 then 0.5 m/s; then the auto-disarm
    assert 8.0 <= took <= 45.0, f"landed and disarmed {took:.1f} s after LANDING"


# ---------------------------------------------------------------- the autopilot's fence

FENCE_OUT = (60.0, 0.0, -ALT_M)  # 28 m north of scenario-1's grid + margin (0..30 m, 2 m)
VELOCITY_ONLY_MASK = 0b110111000111  # SET_POSITION_TARGET_LOCAL_NED: velocity only, no yaw


def _fly_north_by_velocity(c: VClient, speed_m_s: float, vehicle_s: float, until) -> bool:
    """Velocity targets north at 10 Hz (vehicle time) until ``until()``, or ``vehicle_s``."""
    v0, next_v = c.now_v(), c.now_v()
    while c.now_v() - v0 < vehicle_s:
        if until():
            return True
        if c.now_v() >= next_v:
            next_v += 0.1
            c.conn.mav.set_position_target_local_ned_send(int(c.now_v() * 1000) & 0xFFFFFFFF, *c.target,
                                                          mavlink.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY_MASK,
                                                          0, 0, 0, speed_m_s, 0, 0, 0, 0, 0, 0, 0)
        c.spin()
    return bool(until())


def test_fence_uploaded_verified_and_enforced(target):
    """The mission's fence (scenario-1's grid + margin, the altitude ceiling, action RTL) goes up
    with the mission protocol, reads back the same, and the autopilot acts on a breach by a
    client's setpoint outside it: RTL (ArduCopter, said in a STATUSTEXT) or Return (PX4, its
    HEARTBEAT reporting the failsafe)."""
    from companion import ekf_origin, fence_upload
    from companion.core.grid import GlobalOrigin
    from companion.core.mission import Fence, load_mission

    mission = load_mission("mission_configs/scenario-1.yaml")
    mission = mission.replace(fence=Fence(action="rtl", after_flight="remove"))
    c = connect(target)
    link = ClientLink(c)
    origin = ekf_origin.wait_for_origin(link, c.target[0], 1)
    assert isinstance(origin, GlobalOrigin), origin
    result = fence_upload.install(fence_upload.LinkExchange(link, c.target[0], 1), mission, c.flavour,
                                  ekf_origin=origin)
    assert result.ok, result.reason
    c.inbox = None
    airborne(c)
    fly_to_hop(c)  # inside the fence: nothing happens
    assert c.mode_is(guided(c))
    texts_before = len(c.texts)
    rtl = "AUTO.RTL" if px4(c) else "RTL"
    c.stream(FENCE_OUT)
    if px4(c):  # PX4 takes the target outside and acts on the breach on the way
        assert c.wait(lambda: c.mode_is(rtl), 30.0), c.diagnostics()
        c.run_for(2.0)  # its texts follow the mode change
    else:  # ArduCopter's GUIDED refuses a destination outside the fence: it stays; velocity crosses it
        c.run_for(3.0)
        assert c.horizontal_error(HOP) < 1.0 and c.mode_is("GUIDED"), c.diagnostics()
        c.stream(None)
        if not target.is_mock:  # its avoidance (AVOID_ENABLE) would stop a velocity short of the fence
            assert c.set_param("AVOID_ENABLE", 0, mavlink.MAV_PARAM_TYPE_INT8) is not None
        assert _fly_north_by_velocity(c, 5.0, 30.0, lambda: c.mode_is(rtl)), c.diagnostics()
    if px4(c):
        # PX4 SIH v1.16 reports it as a failsafe in its HEARTBEAT (system_status CRITICAL); its
        # geofence notice is an event, and no STATUSTEXT reached the client's link (observed)
        assert c.hb.system_status == mavlink.MAV_STATE_CRITICAL, c.diagnostics()
    else:
        said = " | ".join(c.texts[texts_before:]).lower()
        assert "fence" in said, c.texts[texts_before:]

