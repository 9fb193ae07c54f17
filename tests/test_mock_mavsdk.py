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
from polling import wait_until

from sim.standins.netutil import free_udp_port

SPEEDUP = 2.0  # MAVSDK streams setpoints at 20 Hz wall = 10 Hz vehicle: above PX4's 2 Hz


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

            # gyro/accel/mag, local/global/home position, armable
            wait_until(telemetry.health_all_ok, 10.0, "MAVSDK: all health checks ok", 0.05)
            action.set_takeoff_altitude(4.0)  # PX4: PARAM_SET MIS_TAKEOFF_ALT
            assert action.get_takeoff_altitude() == pytest.approx(4.0)
            action.arm()
            wait_until(telemetry.armed, 5.0, "MAVSDK: armed", 0.05)
            action.takeoff()
            wait_until(lambda: telemetry.position_velocity_ned().position.down_m < -3.8, 10.0, "the takeoff to 4 m",
                       0.05)
            wait_until(lambda: telemetry.flight_mode() == FlightMode.HOLD, 5.0, "HOLD (AUTO.LOITER)", 0.05)

            target = PositionNedYaw(12.0, -6.0, -5.0, 0.0)
            offboard.set_position_ned(target)  # MAVSDK now streams it at 20 Hz
            # MAVSDK streams the setpoint for over 1.5 vehicle s before the switch, the documented flow
            # (one setpoint also does: tests/test_conformance)
            time.sleep(1.5 / SPEEDUP + 0.3)  # paces the sender: MAVSDK's setpoint stream, before offboard.start()
            offboard.start()
            wait_until(lambda: telemetry.flight_mode() == FlightMode.OFFBOARD, 5.0, "OFFBOARD", 0.05)

            def reached():
                p = telemetry.position_velocity_ned().position
                return abs(p.north_m - 12.0) < 0.2 and abs(p.east_m + 6.0) < 0.2 and abs(p.down_m + 5.0) < 0.2
            wait_until(reached, 15.0, "the vehicle to reach (12, -6, -5)", 0.05)
            home = telemetry.home()
            assert abs(home.latitude_deg - 47.397742) < 1e-5
            assert telemetry.in_air()
        finally:
            m.destroy()
        assert proc.poll() is None, "the mock vehicle died under MAVSDK"
