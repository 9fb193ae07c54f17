"""The companion waits for a real autopilot's readiness before arming (companion/readiness.py):
ArduCopter SITL is started and the companion connects at once, ~40 vehicle s before the EKF uses
GPS; it must wait, then arm at the first attempt."""

from __future__ import annotations

import numpy as np
import pytest
from polling import wait_until

from companion import autopilot as ap
from companion.controller import Controller, Options
from companion.core.errors import UserError
from companion.core.mission import load_mission
from companion.core.policy_file import Policy
from companion.flight_log import FlightLog
from companion.link import open_link
from companion.mavlink import mavlink
from companion.readiness import wait_until_ready
from sim.standins.sitl import Sitl
from tests.sitl_support import require_sitl


@pytest.mark.sitl
def test_companion_waits_for_arducopter_readiness_then_arms(tmp_path):
    require_sitl("ardupilot")
    m = load_mission("mission_configs/scenario-1.yaml")
    with Sitl("ardupilot", speedup=10.0, wait_ready=False) as s:
        link = s.in_namespace(lambda: _open_retrying(s.companion_url))
        ctl = Controller(m, Policy(np.zeros((m.n_states, 9)), {}, "zero.npz"), link, None,
                         FlightLog(tmp_path / "log"), Options())
        comp = ctl.pilot
        try:
            comp.wait_for(lambda: comp.v.sysid is not None, "HEARTBEAT")  # at most 10 s of silence
            comp.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_SYS_STATUS, 1e6,
                         what="SYS_STATUS rate")
            comp.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1e5,
                         what="LOCAL_POSITION_NED rate")
            assert comp.readiness.missing(comp.v), "ready already: the test would show nothing"
            took = wait_until_ready(comp, 120.0)
            assert took > 10.0  # ArduCopter is ready ~42 vehicle s after boot
            assert comp.v.pos is not None and comp.readiness.prearm_ok
            comp.set_mode(ap.copter_mode("GUIDED"))
            comp.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, what="arm")  # raises if refused
            comp.wait_for(lambda: comp.v.armed, "armed", vehicle_s=5.0)
        finally:
            link.conn.close()


def _open_retrying(url: str):
    def try_open():
        try:
            return open_link(url, "autopilot", 191, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)
        except UserError:
            return None  # its TCP port not open yet

    return wait_until(try_open, 10.0, f"{url} to take a connection", 0.2)
