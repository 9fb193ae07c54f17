"""companion/autopilot_params.py (parameter encodings) and companion/landing.py (the landing limit)."""

from __future__ import annotations

import pytest

from companion import autopilot_params, landing
from companion.mavlink import mavlink


@pytest.mark.parametrize("value,ptype", [(0, mavlink.MAV_PARAM_TYPE_INT32), (4, mavlink.MAV_PARAM_TYPE_INT32),
                                         (-1, mavlink.MAV_PARAM_TYPE_INT32), (3, mavlink.MAV_PARAM_TYPE_INT8),
                                         (12.5, mavlink.MAV_PARAM_TYPE_REAL32)])
def test_px4_bytewise_round_trip(value, ptype):
    wire = autopilot_params.encode("px4", value, ptype)
    assert autopilot_params.decode("px4", wire, ptype) == pytest.approx(value)


def test_px4_int_is_bytewise_ardupilot_is_a_cast():
    wire = autopilot_params.encode("px4", 1, mavlink.MAV_PARAM_TYPE_INT32)
    assert wire != 1.0 and abs(wire) < 1e-40  # the int's bits: a denormal float (PX4 SIH sent 1.4e-45)
    assert autopilot_params.decode("px4", 1.401298464324817e-45, mavlink.MAV_PARAM_TYPE_INT32) == 1.0
    assert autopilot_params.encode("ardupilot", 1, mavlink.MAV_PARAM_TYPE_INT8) == 1.0
    assert autopilot_params.decode("ardupilot", 50.0, mavlink.MAV_PARAM_TYPE_INT16) == 50.0


def test_land_limit_from_altitude_and_descent_speed():
    px4 = landing.descent_speed_m_s("px4", {"MPC_LAND_SPEED": 0.7})
    ardu = landing.descent_speed_m_s("ardupilot", {"LAND_SPEED": 50.0})
    assert px4 == pytest.approx(0.7) and ardu == pytest.approx(0.5)
    assert landing.descent_speed_m_s("px4", {}) == pytest.approx(0.7)  # no answer: the stock value
    # 11 m at 0.5 m/s: 22 s of descent, x1.5, + 20 s: more than the descent, in vehicle time
    assert landing.land_limit_vehicle_s(11.0, ardu) == pytest.approx(1.5 * 22 + 20)
    assert landing.land_limit_vehicle_s(11.0, px4) > 11.0 / 0.7
    # the old fixed 20 s of wall time was short at 1x for either autopilot
    assert landing.land_limit_vehicle_s(11.0, px4) > 20.0
