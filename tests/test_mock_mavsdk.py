"""MAVSDK 4.x (native binding) as a real client of the mock vehicle, PX4 flavour: connect, wait
for the autopilot, arm, take off, start offboard with NED position setpoints, reach them."""

from __future__ import annotations

import time

import pytest
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.offboard import Offboard, PositionNedYaw
from mavsdk.plugins.telemetry import FlightMode, Telemetry
from mock_vehicle_support import mock_process

from sim.standins.netutil import free_udp_port

SPEEDUP = 2.0  # MAVSDK streams setpoints at 20 Hz wall = 10 Hz vehicle: above PX4's 2 Hz


def _wait(pred, timeout_s: float, poll_s: float = 0.05):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(poll_s)
    return pred()


def test_mavsdk_px4_arm_takeoff_offboard_position(tmp_path):
    port = free_udp_port()
    with mock_process("--link", f"udpout:127.0.0.1:{port}", "--flavour", "px4", "--speedup", str(SPEEDUP),
                      stderr_path=tmp_path / "events.jsonl") as proc:
        m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            assert m.add_any_connection(f"udpin://127.0.0.1:{port}").name == "SUCCESS"
            system = m.first_autopilot(10.0)
            assert system is not None, "MAVSDK saw no autopilot"
            action, telemetry, offboard = Action(system), Telemetry(system), Offboard(system)

            assert _wait(telemetry.health_all_ok, 10.0)  # gyro/accel/mag, local/global/home position, armable
            action.set_takeoff_altitude(4.0)  # PX4: PARAM_SET MIS_TAKEOFF_ALT
            assert action.get_takeoff_altitude() == pytest.approx(4.0)
            action.arm()
            assert _wait(telemetry.armed, 5.0)
            action.takeoff()
            assert _wait(lambda: telemetry.position_velocity_ned().position.down_m < -3.8, 10.0)
            assert _wait(lambda: telemetry.flight_mode() == FlightMode.HOLD, 5.0)  # AUTO.LOITER

            target = PositionNedYaw(12.0, -6.0, -5.0, 0.0)
            offboard.set_position_ned(target)  # MAVSDK now streams it at 20 Hz
            time.sleep(1.5 / SPEEDUP + 0.3)  # a stream first (one setpoint also does: tests/test_conformance)
            offboard.start()
            assert _wait(lambda: telemetry.flight_mode() == FlightMode.OFFBOARD, 5.0)

            def reached():
                p = telemetry.position_velocity_ned().position
                return abs(p.north_m - 12.0) < 0.2 and abs(p.east_m + 6.0) < 0.2 and abs(p.down_m + 5.0) < 0.2
            assert _wait(reached, 15.0), f"not reached: {telemetry.position_velocity_ned().position}"
            home = telemetry.home()
            assert abs(home.latitude_deg - 47.397742) < 1e-5
            assert telemetry.in_air()
        finally:
            m.destroy()
        assert proc.poll() is None, "the mock vehicle died under MAVSDK"
