"""The mock vehicle's geofence: the fence mission protocol, the flavours' parameters and SYS_STATUS
bits, and a breach by a test client (a setpoint outside) -> RTL / Return in HEARTBEAT and STATUSTEXT."""

from __future__ import annotations

import time

import pytest

from companion import autopilot_params
from companion.mavlink import mavlink, mavutil
from sim.standins.mock_vehicle.fence import ardupilot_fence_names
from sim.standins.mock_vehicle.flavours import ARDUPILOT, FLAVOURS, PX4
from sim.standins.mock_vehicle.vehicle import MockVehicle, VehicleConfig
from tests.mock_vehicle_support import Client, mock_in_thread

FENCE = mavlink.MAV_MISSION_TYPE_FENCE
INCL = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
ENC = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
SQUARE_NED = [(-2.0, -2.0), (-2.0, 12.0), (12.0, 12.0), (12.0, -2.0)]


def _in(msg):
    msg.pack(ENC)  # a header, as a received message has
    return msg


def _items(v: MockVehicle, ring=SQUARE_NED, command=INCL, frame=mavlink.MAV_FRAME_GLOBAL_INT, n=None):
    out = []
    for seq, (x, y) in enumerate(ring):
        lat, lon, _ = v.global_of(x, y, 0.0)
        out.append(_in(mavlink.MAVLink_mission_item_int_message(1, 1, seq, frame, command, 0, 1,
                                                                len(ring) if n is None else n, 0, 0, 0, lat, lon,
                                                                0.0, FENCE)))
    return out


def _upload(v: MockVehicle, items, t=0.0) -> list:
    """The replies of a whole upload, answering each MISSION_REQUEST_INT with the item asked for."""
    replies = v.handle(_in(mavlink.MAVLink_mission_count_message(1, 1, len(items), FENCE)), t)
    seen = list(replies)
    while replies and replies[-1].get_type() == "MISSION_REQUEST_INT":
        assert replies[-1].mission_type == FENCE
        replies = v.handle(items[replies[-1].seq], t)
        seen += replies
    return seen


def _download(v: MockVehicle, t=0.0) -> list:
    (count,) = v.handle(_in(mavlink.MAVLink_mission_request_list_message(1, 1, FENCE)), t)
    assert count.get_type() == "MISSION_COUNT" and count.mission_type == FENCE
    return [v.handle(_in(mavlink.MAVLink_mission_request_int_message(1, 1, s, FENCE)), t)[0]
            for s in range(count.count)]


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_upload_read_back_clear(flavour):
    v = MockVehicle(VehicleConfig(flavour=FLAVOURS[flavour]))
    items = _items(v)
    replies = _upload(v, items)
    assert [r.get_type() for r in replies] == ["MISSION_REQUEST_INT"] * 4 + ["MISSION_ACK"]
    assert [r.seq for r in replies[:4]] == [0, 1, 2, 3] and replies[-1].type == mavlink.MAV_MISSION_ACCEPTED
    back = _download(v)
    assert [(m.command, m.x, m.y, m.param1, m.frame) for m in back] == \
           [(m.command, m.x, m.y, m.param1, m.frame) for m in items]
    (ack,) = v.handle(_in(mavlink.MAVLink_mission_clear_all_message(1, 1, FENCE)), 0.0)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and _download(v) == []
    # a repeated item (its request lost on the way) is asked for again, not stored twice
    v.handle(_in(mavlink.MAVLink_mission_count_message(1, 1, 4, FENCE)), 0.0)
    v.handle(items[0], 0.0)
    (again,) = v.handle(items[0], 0.0)
    assert again.get_type() == "MISSION_REQUEST_INT" and again.seq == 1


@pytest.mark.parametrize("edit, result", [
    ({"n": 2}, mavlink.MAV_MISSION_INVALID_PARAM1),
    ({"command": mavlink.MAV_CMD_NAV_WAYPOINT}, mavlink.MAV_MISSION_UNSUPPORTED),
    ({"frame": mavlink.MAV_FRAME_LOCAL_NED}, mavlink.MAV_MISSION_UNSUPPORTED_FRAME),
], ids=["too-few-vertices", "not-a-vertex", "local-frame"])
def test_bad_fence_refused_and_old_one_kept(edit, result):
    v = MockVehicle(VehicleConfig(flavour=ARDUPILOT))
    _upload(v, _items(v))
    assert _upload(v, _items(v, **edit))[-1].type == result
    assert len(_download(v)) == 4  # the fence that was there stays


def _fence_bits(v: MockVehicle):
    m = v.build(mavlink.MAVLINK_MSG_ID_SYS_STATUS, 0.0)
    bit = mavlink.MAV_SYS_STATUS_GEOFENCE
    return (bool(m.onboard_control_sensors_present & bit), bool(m.onboard_control_sensors_enabled & bit),
            bool(m.onboard_control_sensors_health & bit))


def test_sys_status_geofence_bits_by_flavour():
    ap = MockVehicle(VehicleConfig(flavour=ARDUPILOT))
    assert _fence_bits(ap) == (True, False, True)   # stock copter: FENCE_TYPE 7 (circle) present, not enabled
    ap.params.set("FENCE_ENABLE", 1)
    assert _fence_bits(ap) == (True, True, True)
    ap.params.set("FENCE_ACTION", 0)               # report only: not enabled
    assert _fence_bits(ap) == (True, False, True)
    ap.params.set("FENCE_TYPE", 4)                 # polygons only, none uploaded: not present
    assert _fence_bits(ap) == (False, False, True)
    _upload(ap, _items(ap))
    assert _fence_bits(ap)[0]
    px4 = MockVehicle(VehicleConfig(flavour=PX4))
    _upload(px4, _items(px4))
    assert _fence_bits(px4) == (False, False, False)  # PX4's SYS_STATUS has no geofence bit


def test_ardupilot_fence_names_as_ac_fence():
    assert ardupilot_fence_names(4) == "Polygon fence"
    assert ardupilot_fence_names(5) == "Max Alt and Polygon fences"
    assert ardupilot_fence_names(7) == "Max Alt, Circle and Polygon fences"


def test_gps_global_origin_on_request():
    v = MockVehicle(VehicleConfig(flavour=PX4))
    o = v.build(mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, 1.0)
    assert (o.latitude, o.longitude) == v.global_of(0.0, 0.0, 0.0)[:2]


# ---------------------------------------------------------------- a breach on the wire


VELOCITY_ONLY_MASK = 0b110111000111  # SET_POSITION_TARGET_LOCAL_NED: velocity only, no yaw


def _wait_text(c: Client, words: str, timeout_s: float):
    return c.wait("STATUSTEXT", timeout_s, lambda m: words in m.text)


def _upload_over(c: Client, ring_latlon) -> int:
    c.conn.mav.mission_count_send(*c.target, len(ring_latlon), FENCE)
    while True:
        m = c.wait(["MISSION_REQUEST_INT", "MISSION_ACK"], 3.0)
        assert m is not None, "no answer to the fence upload"
        if m.get_type() == "MISSION_ACK":
            return m.type
        lat, lon = ring_latlon[m.seq]
        c.conn.mav.mission_item_int_send(*c.target, m.seq, mavlink.MAV_FRAME_GLOBAL_INT, INCL, 0, 1,
                                         len(ring_latlon), 0, 0, 0, lat, lon, 0.0, FENCE)


def _param(c: Client, name: str, value: float, ptype: int) -> None:
    c.conn.param_set_send(name, value, ptype)
    assert c.wait("PARAM_VALUE", 3.0, lambda m: m.param_id == name) is not None


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_breach_by_a_setpoint_outside_makes_the_vehicle_return(flavour):
    with mock_in_thread(flavour, speedup=5.0) as (server, url):
        c = Client(url)
        try:
            assert c.wait_heartbeat() is not None
            v = server.vehicle
            ring = [v.global_of(x, y, 0.0)[:2] for x, y in SQUARE_NED]
            assert _upload_over(c, ring) == mavlink.MAV_MISSION_ACCEPTED
            if flavour == "ardupilot":
                _param(c, "FENCE_ENABLE", 1, mavlink.MAV_PARAM_TYPE_INT8)
                # as ArduCopter's GUIDED (ModeGuided::set_destination): no destination outside the fence
                assert v.rejects_destination(30.0, 5.0) and not v.rejects_destination(5.0, 5.0)
                assert c.set_mode("GUIDED").result == mavlink.MAV_RESULT_ACCEPTED
                assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
                assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5).result == \
                    mavlink.MAV_RESULT_ACCEPTED
                c.stream_setpoints((5.0, 5.0, -5.0), 6.0, until=lambda m: abs(m.z + 5.0) < 0.3)
                words, rtl = "Polygon fence breached", "RTL"
            else:
                # Return; PX4 carries an integer's bits in the float (bytewise)
                _param(c, "GF_ACTION", autopilot_params.encode("px4", 3, mavlink.MAV_PARAM_TYPE_INT32),
                       mavlink.MAV_PARAM_TYPE_INT32)
                c.stream_setpoints((5.0, 5.0, -5.0), 0.3)
                assert c.set_mode("OFFBOARD").result == mavlink.MAV_RESULT_ACCEPTED
                assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
                c.stream_setpoints((5.0, 5.0, -5.0), 6.0, until=lambda m: abs(m.z + 5.0) < 0.3)
                words, rtl = "Geofence: approaching or outside geofence", "RTL"
            assert v.params.get("GF_ACTION" if flavour == "px4" else "FENCE_ENABLE") in (3, 1)
            # the test client's setpoint outside the fence (30 m north; the fence ends at 12 m). The
            # ArduPilot flavour refuses that destination in GUIDED, as ArduCopter does
            # (ModeGuided::set_destination): a velocity north crosses the fence instead
            text = None
            deadline = time.monotonic() + 10.0
            while text is None and time.monotonic() < deadline:
                if flavour == "ardupilot":
                    c.conn.mav.set_position_target_local_ned_send(0, *c.target, mavlink.MAV_FRAME_LOCAL_NED,
                                                                  VELOCITY_ONLY_MASK, 0, 0, 0, 5.0, 0, 0, 0, 0, 0,
                                                                  0, 0)
                else:
                    c.setpoint(30.0, 5.0, -5.0)
                text = c.wait("STATUSTEXT", 0.05, lambda m: words in m.text)
            assert text is not None, f"no {words!r}"
            hb = c.wait("HEARTBEAT", 3.0, lambda m: mavutil.mode_string_v10(m) == rtl)
            assert hb is not None and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            if flavour == "ardupilot":  # and its SYS_STATUS says the fence is breached (not healthy)
                ss = c.wait("SYS_STATUS", 3.0)
                assert not ss.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_GEOFENCE
        finally:
            c.close()
