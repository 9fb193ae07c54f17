"""The geographic grid: deployment.origin's validation, the autopilots' projections, cells on the map
and in an EKF origin's local frame, and the wait for GPS_GLOBAL_ORIGIN."""

from __future__ import annotations

import copy
import math
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from companion import ekf_origin
from companion.core import grid
from companion.core.errors import UserError
from companion.core.mission import load_mission, mission_from_dict
from companion.mavlink import mavlink

ROOT = Path(__file__).resolve().parents[1]
BASE = yaml.safe_load((ROOT / "mission_configs" / "scenario-1.yaml").read_text())
ZURICH = (47.397742, 8.545594)


def _geo(**origin) -> dict:
    d = copy.deepcopy(BASE)
    dep = d["deployment"]
    del dep["origin_ned_m"], dep["ruav_altitude_m"]
    dep["origin"] = {"lat": ZURICH[0], "lon": ZURICH[1], "heading_deg": 0.0, "alt_m": 10.0, "alt_ref": "home",
                     **origin}
    return d


def _write(tmp_path, data) -> Path:
    p = tmp_path / "field.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_geographic_origin_loads_and_round_trips():
    m = mission_from_dict(_geo(heading_deg=30.0, alt_m=12.0))
    assert m.deployment.origin.heading_deg == 30.0 and m.deployment.origin_ned_m is None
    assert m.deployment.ruav_altitude_m == 12.0  # origin.alt_m is the rUAVs' altitude
    assert mission_from_dict(m.to_dict()) == m   # a run's saved config loads back to the same mission
    local = mission_from_dict(copy.deepcopy(BASE))
    assert "origin" not in local.to_dict()["deployment"]


@pytest.mark.parametrize("edit, key, word", [
    (lambda d: d["deployment"]["origin"].update(lat=91.0), "deployment.origin.lat", "<= 90"),
    (lambda d: d["deployment"]["origin"].update(lat=-90.5), "deployment.origin.lat", ">= -90"),
    (lambda d: d["deployment"]["origin"].update(lon=181.0), "deployment.origin.lon", "<= 180"),
    (lambda d: d["deployment"]["origin"].update(heading_deg="north"), "deployment.origin.heading_deg", "number"),
    (lambda d: d["deployment"]["origin"].update(alt_ref="amsl"), "deployment.origin.alt_ref", "home"),
    (lambda d: d["deployment"].update(origin_ned_m=[0.0, 0.0]), "deployment.origin_ned_m", "not both"),
    (lambda d: d["deployment"].update(ruav_altitude_m=10.0), "deployment.ruav_altitude_m", "origin.alt_m"),
    (lambda d: d["deployment"]["origin"].pop("lat"), "deployment.origin.lat", "missing key"),
    (lambda d: d["deployment"].update(origin=[47.0, 8.0]), "deployment.origin", "mapping"),
], ids=["lat-high", "lat-low", "lon-high", "heading-text", "amsl", "both-forms", "two-altitudes", "no-lat",
        "not-mapping"])
def test_origin_errors_name_file_and_field(tmp_path, edit, key, word):
    d = _geo()
    edit(d)
    path = _write(tmp_path, d)
    with pytest.raises(UserError) as e:
        load_mission(path)
    msg = str(e.value)
    assert str(path) in msg and f"{key}:" in msg and word in msg, msg


def test_origin_error_via_cli_is_one_line_exit_2(tmp_path):
    d = _geo(lat=123.0)
    path = _write(tmp_path, d)
    r = subprocess.run([sys.executable, "-m", "sim.cli", "simulate", "--mission", str(path), "--policy", "random",
                        "--batteries", "80,70,90", "--start-cell", "1,1"],
                       check=False, capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "deployment.origin.lat" in r.stderr


@pytest.mark.parametrize("projection", grid.PROJECTIONS)
@pytest.mark.parametrize("north, east", [(0.0, 0.0), (25.0, -13.0), (-400.0, 1200.0)])
def test_projection_round_trip(projection, north, east):
    lat, lon = grid.reproject_ne(*ZURICH, north, east, projection)
    n2, e2 = grid.project_ne(*ZURICH, lat, lon, projection)
    assert math.isclose(n2, north, abs_tol=1e-6) and math.isclose(e2, east, abs_tol=1e-6)


def test_projection_known_distances():
    # one degree of latitude on each autopilot's sphere: 2 pi R / 360
    for projection, radius in (("px4", 6371000.0), ("ardupilot", 6378100.0)):
        n, e = grid.project_ne(10.0, 20.0, 11.0, 20.0, projection)
        assert math.isclose(n, 2 * math.pi * radius / 360, rel_tol=1e-9) and abs(e) < 1e-6
    # 0.001 degree of longitude at 60 N: half the equator's length, on ArduPilot's cos(mean lat) scale
    n, e = grid.project_ne(60.0, 0.0, 60.0, 0.001, "ardupilot")
    assert n == 0.0 and math.isclose(e, 0.001 * math.pi / 180 * 6378100.0 * 0.5, rel_tol=1e-9)
    # the two autopilots place a point 30 m away within 4 cm of each other (radii 0.11 % apart)
    lat, lon = grid.reproject_ne(*ZURICH, 21.0, 21.0, "px4")
    a, b = grid.project_ne(*ZURICH, lat, lon, "px4"), grid.project_ne(*ZURICH, lat, lon, "ardupilot")
    assert 0.01 < math.dist(a, b) < 0.04


def test_cells_on_the_map_heading_zero_and_rotated():
    m = mission_from_dict(_geo())
    origin = grid.GlobalOrigin(*ZURICH, 489.4)
    for cell in range(m.grid.n_cells):
        n, e = grid.cell_centre_ne(cell, m.grid.cols, m.grid.cell_size_m)
        got = grid.cell_ned_from_origin(m, cell, origin, "px4")
        assert math.dist(got[:2], (n, e)) < 1e-6 and got[2] == -11.0
    # rows heading 90 (east): cell (0, 0)'s centre is 5 m east and 5 m south of the corner
    rot = mission_from_dict(_geo(heading_deg=90.0))
    n, e, _ = grid.cell_ned_from_origin(rot, 0, origin, "px4")
    assert math.isclose(n, -5.0, abs_tol=1e-6) and math.isclose(e, 5.0, abs_tol=1e-6)
    # heading 30: the row axis (cell (2, 0) minus cell (0, 0)) points 30 degrees east of north, 20 m long
    rot = mission_from_dict(_geo(heading_deg=30.0))
    a, b = (grid.cell_ned_from_origin(rot, c, origin, "ardupilot") for c in (0, 6))
    dn, de = b[0] - a[0], b[1] - a[1]
    assert math.isclose(math.degrees(math.atan2(de, dn)), 30.0, abs_tol=1e-3)
    assert math.isclose(math.hypot(dn, de), 20.0, rel_tol=2e-3)
    # home 0.4 m below the EKF origin: the setpoint's z follows home, the altitude being above home
    assert grid.cell_ned_from_origin(m, 4, origin, "px4", home_down_m=0.4)[2] == pytest.approx(-10.6)


def test_localise_places_the_corner_and_refuses_a_rotated_grid():
    m = mission_from_dict(_geo())
    # the EKF origin 100 m south and 50 m west of the corner
    lat, lon = grid.reproject_ne(*ZURICH, -100.0, -50.0, "px4")
    local = grid.localise(m, grid.GlobalOrigin(lat, lon, 480.0), "px4")
    # (a millimetre: the projection about another point is not a pure translation)
    assert local.deployment.origin_ned_m == pytest.approx((100.0, 50.0), abs=2e-3)
    assert grid.cell_setpoint_ned(local, 4) == pytest.approx((115.0, 65.0, -11.0), abs=2e-3)
    with pytest.raises(UserError, match="EKF origin"):
        grid.cell_setpoint_ned(m, 4)
    with pytest.raises(ValueError, match="rotation"):
        grid.localise(mission_from_dict(_geo(heading_deg=15.0)), grid.GlobalOrigin(lat, lon, 480.0), "px4")


# ---------------------------------------------------------------- waiting for GPS_GLOBAL_ORIGIN


class FakeAutopilot:
    """A link whose every poll is 0.1 s of vehicle time: SYSTEM_TIME, and GPS_GLOBAL_ORIGIN only
    on request (``answer``) or streamed (``stream``)."""

    def __init__(self, answer=True, stream=False, result=mavlink.MAV_RESULT_ACCEPTED):
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.t_ms = 1000
        self.answer, self.stream, self.result = answer, stream, result
        self.requests = 0
        self.pending: list = []

    def _stamp(self, msg):
        msg.pack(self.mav)
        return msg

    def send(self, msg):
        if msg.get_type() == "COMMAND_LONG" and msg.command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            assert int(msg.param1) == mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN
            self.requests += 1
            self.pending.append(self._stamp(mavlink.MAVLink_command_ack_message(msg.command, self.result)))
            if self.answer:
                self.pending.append(self._origin())

    def _origin(self):
        return self._stamp(mavlink.MAVLink_gps_global_origin_message(473977420, 85455940, 489400))

    def poll(self):
        self.t_ms += 100
        out = [self._stamp(mavlink.MAVLink_system_time_message(0, self.t_ms))]
        if self.stream and self.t_ms % 1000 == 0:
            out.append(self._origin())
        out, self.pending = out + self.pending, []
        return out


def test_origin_on_request():
    fake = FakeAutopilot()
    o = ekf_origin.wait_for_origin(fake, 1, wall=lambda: 0.0)
    assert o == grid.GlobalOrigin(47.397742, 8.545594, 489.4) and fake.requests == 1


def test_origin_streamed_needs_no_second_request():
    fake = FakeAutopilot(answer=False, stream=True)
    seen = []
    o = ekf_origin.wait_for_origin(fake, 1, on_message=seen.append, wall=lambda: 0.0)
    assert isinstance(o, grid.GlobalOrigin) and fake.requests <= 1
    assert any(m.get_type() == "SYSTEM_TIME" for m in seen)  # other messages passed on


def test_no_origin_is_a_clear_refusal_on_vehicle_time():
    fake = FakeAutopilot(answer=False, result=mavlink.MAV_RESULT_FAILED)
    why = ekf_origin.wait_for_origin(fake, 1, timeout_vehicle_s=5.0, wall=lambda: 0.0)
    assert isinstance(why, str) and "no EKF origin from system 1 within 5 vehicle s" in why and "FAILED" in why
    assert 4 <= fake.requests <= 6  # asked about once per vehicle second
    assert fake.t_ms - 1000 == pytest.approx(5000, abs=200)


def test_silent_autopilot_ends_on_the_wall_bound():
    class Silent:
        sent = 0

        def poll(self):
            return []

        def send(self, msg):
            self.sent += 1

    ticks = iter(range(1000))
    why = ekf_origin.wait_for_origin(Silent(), 1, timeout_vehicle_s=3.0, wall=lambda: float(next(ticks)))
    assert "no message with a vehicle timestamp" in why


# ---------------------------------------------------------------- the shipped geographic mission

SITL_HOME = grid.GlobalOrigin(47.397742, 8.545594, 489.4)  # PX4 SIH's default home (../shared/sitl)


@pytest.mark.parametrize("projection", grid.PROJECTIONS)
def test_scenario_1_field_cells_are_scenario_1s(projection):
    field = load_mission(ROOT / "mission_configs" / "scenario-1-field.yaml")
    local = load_mission(ROOT / "mission_configs" / "scenario-1.yaml")
    assert field.fingerprint() == local.fingerprint()  # the shipped scenario-1 policy flies it
    for cell in range(local.grid.n_cells):
        got = grid.cell_ned_from_origin(field, cell, SITL_HOME, projection)
        assert math.dist(got, grid.cell_setpoint_ned(local, cell)) < 0.05, (cell, got)
    localised = grid.localise(field, SITL_HOME, projection)
    for cell in range(local.grid.n_cells):
        assert math.dist(grid.cell_setpoint_ned(localised, cell), grid.cell_setpoint_ned(local, cell)) < 0.05


def test_local_only_users_refuse_a_geographic_mission_with_one_line():
    from companion.geofence import Geofence

    field = load_mission(ROOT / "mission_configs" / "scenario-1-field.yaml")
    with pytest.raises(UserError, match=r"deployment\.origin"):
        Geofence.for_mission(field)
    local = grid.localise(field, SITL_HOME, "px4")
    assert Geofence.for_mission(local).north_max_m == pytest.approx(32.0, abs=1e-6)
    assert mission_from_dict(field.to_dict(), field.source) == field  # the fence section round-trips too
