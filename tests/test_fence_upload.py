"""The companion's fence: upload, read back, compare, parameters, refusals with a reason, and the
after-flight restore/remove/keep, against the mock vehicle in-process and over UDP."""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path

import pytest

from companion import autopilot_params, ekf_origin, fence_upload
from companion.core import grid
from companion.core.mission import Fence, load_mission
from companion.link import open_link
from companion.mavlink import mavlink
from sim.standins.mock_vehicle.flavours import FLAVOURS
from sim.standins.mock_vehicle.vehicle import MockVehicle, VehicleConfig
from tests.mock_vehicle_support import mock_in_thread

ROOT = Path(__file__).resolve().parents[1]
FIELD = load_mission(ROOT / "mission_configs" / "scenario-1-field.yaml")
LOCAL = load_mission(ROOT / "mission_configs" / "scenario-1.yaml").replace(fence=Fence())


class VehicleLink:
    """A Link straight into a MockVehicle: what is sent is handled at once, the replies wait for
    poll(); ``drop(n)`` loses the n-th message sent (either way)."""

    def __init__(self, vehicle: MockVehicle, drop=lambda n: False):
        self.v, self.drop = vehicle, drop
        self.enc_out = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        self.enc_in = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.queue: list = []
        self.n = 0

    def send(self, msg) -> None:
        self.n += 1
        if self.drop(self.n):
            return
        msg.pack(self.enc_out)
        for r in self.v.handle(msg, 1.0):
            r.pack(self.enc_in)
            self.queue.append(r)

    def poll(self) -> list:
        out, self.queue = self.queue, []
        return out


def _ticking_wall():
    ticks = itertools.count()
    return lambda: next(ticks) * 0.25  # each look at the clock: a quarter second later


def _exchange(v, **kw):
    return fence_upload.LinkExchange(VehicleLink(v, **kw), 1, wall=_ticking_wall())


def _vehicle(flavour):
    return MockVehicle(VehicleConfig(flavour=FLAVOURS[flavour]))


def _p(v, name):
    return v.params.get(name)


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_install_uploads_verifies_and_enables(flavour):
    v = _vehicle(flavour)
    res = fence_upload.install(_exchange(v), FIELD, flavour)
    assert res.ok, res.reason
    # the mock holds the grid + 2 m: its corners 2 m outside the grid's, in the mock's own frame
    (command, ring), = v.fence_polygons()
    assert command == mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
    want = [(-2, -2), (-2, 32), (32, 32), (32, -2)]
    assert all(math.dist(a, b) < 0.05 for a, b in zip(ring, want, strict=True)), ring
    if flavour == "ardupilot":
        assert (_p(v, "FENCE_ENABLE"), _p(v, "FENCE_TYPE"), _p(v, "FENCE_ACTION"), _p(v, "FENCE_ALT_MAX")) == \
            (1, 5, 1, 50.0)
        assert v.geofence_status_bits() == (True, True, True)
    else:
        assert (_p(v, "GF_ACTION"), _p(v, "GF_MAX_VER_DIST")) == (3, 50.0)


@pytest.mark.parametrize("after, items_left", [("restore", 3), ("remove", 0), ("keep", 4)])
def test_after_flight(after, items_left):
    v = _vehicle("ardupilot")
    ex = _exchange(v)
    # the site's own fence before the flight: a triangle, and FENCE_ACTION 2 (land)
    site = FIELD.replace(section="failsafe", geofence_margin_m=50.0)
    triangle = fence_upload.polygon_items(site, "ardupilot")[:3]
    triangle = [dataclasses.replace(t, param1=3.0) for t in triangle]
    fence_upload.talk_for(ex, FIELD).upload(triangle)
    v.params.set("FENCE_ACTION", 2)
    mission = FIELD.replace(fence=Fence(after_flight=after))
    res = fence_upload.install(ex, mission, "ardupilot")
    assert res.ok and res.saved.params["FENCE_ACTION"][0] == 2 and len(res.saved.items) == 3
    done = fence_upload.after_flight(ex, mission, "ardupilot", res.saved)
    assert done.ok, done.reason
    assert len(v.fence_items) == items_left
    if after == "restore":
        assert [i.lat_e7 for i in v.fence_items] == [t.lat_e7 for t in triangle]
    assert (_p(v, "FENCE_ACTION"), _p(v, "FENCE_ENABLE")) == ((1, 1) if after == "keep" else (2, 0))


def test_refused_fence_fails_with_the_autopilots_reason(monkeypatch):
    v = _vehicle("px4")
    monkeypatch.setattr(MockVehicle, "_validate", staticmethod(lambda items: mavlink.MAV_MISSION_NO_SPACE))
    res = fence_upload.install(_exchange(v), FIELD, "px4")
    assert not res.ok and "refused the fence" in res.reason and "NO_SPACE" in res.reason
    assert _p(v, "GF_ACTION") == 2  # nothing enabled after a refusal


def test_read_back_mismatch_fails(monkeypatch):
    v = _vehicle("ardupilot")
    real = MockVehicle.set_fence

    def shifted(self, items, now_s):  # an autopilot that stores every vertex 1e-7 degrees off
        real(self, [dataclasses.replace(i, lat_e7=i.lat_e7 + 1) for i in items], now_s)

    monkeypatch.setattr(MockVehicle, "set_fence", shifted)
    res = fence_upload.install(_exchange(v), FIELD, "ardupilot")
    assert not res.ok and "reads back" in res.reason
    assert _p(v, "FENCE_ENABLE") == 0


def test_lossy_link_still_installs():
    v = _vehicle("ardupilot")
    res = fence_upload.install(_exchange(v, drop=lambda n: n % 3 == 0), FIELD, "ardupilot")
    assert res.ok, res.reason


def test_silent_autopilot_fails_with_no_answer():
    v = _vehicle("px4")
    res = fence_upload.install(_exchange(v, drop=lambda n: True), FIELD, "px4")
    assert not res.ok and "no answer" in res.reason


def test_param_read_back_differs(monkeypatch):
    v = _vehicle("px4")
    monkeypatch.setattr(type(v.params), "set", lambda self, name, value: None)  # an autopilot ignoring PARAM_SET
    res = fence_upload.install(_exchange(v), FIELD, "px4")
    assert not res.ok and "reads back" in res.reason and "GF_" in res.reason


def test_local_mission_needs_the_ekf_origin_and_places_the_fence_from_it():
    v = _vehicle("px4")
    res = fence_upload.install(_exchange(v), LOCAL, "px4")
    assert not res.ok and "EKF origin" in res.reason
    origin = grid.GlobalOrigin.from_message(v.build(mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, 0.0))
    assert fence_upload.install(_exchange(v), LOCAL, "px4", ekf_origin=origin).ok
    (_, ring), = v.fence_polygons()
    assert math.dist(ring[2], (32.0, 32.0)) < 0.05


def test_no_fence_section_is_no_fence():
    v = _vehicle("px4")
    res = fence_upload.install(_exchange(v), LOCAL.replace(fence=None), "px4")
    assert res.ok and "no autopilot fence" in res.reason and v.fence_items == []


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_over_udp_with_the_ekf_origin(flavour):
    with mock_in_thread(flavour, speedup=5.0) as (server, url):
        link = open_link(url, "autopilot", 245, 190)
        try:
            origin = ekf_origin.wait_for_origin(link, 1, timeout_vehicle_s=10.0)
            assert isinstance(origin, grid.GlobalOrigin), origin
            res = fence_upload.install(fence_upload.LinkExchange(link, 1), LOCAL, flavour, ekf_origin=origin)
            assert res.ok, res.reason
            assert len(server.vehicle.fence_items) == 4
            done = fence_upload.after_flight(fence_upload.LinkExchange(link, 1), LOCAL, flavour, res.saved)
            assert done.ok and server.vehicle.fence_items == []
            key = "GF_ACTION" if flavour == "px4" else "FENCE_ENABLE"
            assert server.vehicle.params.get(key) == (2 if flavour == "px4" else 0)
        finally:
            link.close()


def test_px4_integer_parameters_travel_bytewise():
    # the value PX4 puts in the float for GF_ACTION 3 is not 3.0; decode gives 3 back
    wire = autopilot_params.encode("px4", 3, mavlink.MAV_PARAM_TYPE_INT32)
    assert wire != 3.0 and autopilot_params.decode("px4", wire, mavlink.MAV_PARAM_TYPE_INT32) == 3


def test_vehicle_outside_the_fence_fails_before_upload():
    v = _vehicle("ardupilot")
    inside = v.global_of(1.0, 1.0, 0.0)
    outside = v.global_of(-5.0, 10.0, 0.0)
    ok = fence_upload.install(_exchange(v), FIELD, "ardupilot", vehicle_latlon=(inside[0] / 1e7, inside[1] / 1e7))
    assert ok.ok, ok.reason
    v2 = _vehicle("ardupilot")
    res = fence_upload.install(_exchange(v2), FIELD, "ardupilot",
                               vehicle_latlon=(outside[0] / 1e7, outside[1] / 1e7))
    assert not res.ok and "outside the fence" in res.reason and v2.fence_items == []
