"""``tuav plan``: a QGroundControl .plan with the documented keys, the fence around the grid, the
rally point at home, one item per cell, from either origin form."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from companion.core import grid
from companion.core.mission import load_mission
from companion.mavlink import mavlink
from sim.cli import main as cli_main
from sim.commands import plan as plan_cmd

ROOT = Path(__file__).resolve().parents[1]
FIELD = ROOT / "mission_configs" / "scenario-1-field.yaml"
LOCAL = ROOT / "mission_configs" / "scenario-1.yaml"
HOME = "47.397742,8.545594,489.4"

# QGroundControl's plan file format (dev guide, "Plan File Format"): required keys per object
TOP_KEYS = {"fileType", "version", "groundStation", "mission", "geoFence", "rallyPoints"}
MISSION_KEYS = {"version", "firmwareType", "vehicleType", "cruiseSpeed", "hoverSpeed", "plannedHomePosition", "items"}
SIMPLE_ITEM_KEYS = {"type", "autoContinue", "command", "doJumpId", "frame", "params"}
GEOFENCE_KEYS = {"version", "polygons", "circles"}
POLYGON_KEYS = {"inclusion", "polygon", "version"}
RALLY_KEYS = {"version", "points"}


def _tuav(*args) -> subprocess.CompletedProcess:
    """In-process (the CLI's own main), but shaped like a finished process."""
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = cli_main(["plan", *args])
    return subprocess.CompletedProcess(args, code, "", err.getvalue())


def _check_structure(p: dict) -> None:
    assert set(p) == TOP_KEYS and p["fileType"] == "Plan" and p["version"] == 1
    m = p["mission"]
    assert set(m) == MISSION_KEYS and m["version"] == 2 and m["vehicleType"] == mavlink.MAV_TYPE_QUADROTOR
    assert m["firmwareType"] in (mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert len(m["plannedHomePosition"]) == 3 and m["items"]
    for i, item in enumerate(m["items"], start=1):
        assert set(item) == SIMPLE_ITEM_KEYS and item["type"] == "SimpleItem" and item["doJumpId"] == i
        assert len(item["params"]) == 7 and item["frame"] == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
    g = p["geoFence"]
    assert set(g) == GEOFENCE_KEYS and g["version"] == 2 and g["circles"] == []
    for poly in g["polygons"]:
        assert set(poly) == POLYGON_KEYS and poly["version"] == 1 and poly["inclusion"] is True
        assert len(poly["polygon"]) >= 3 and all(len(v) == 2 for v in poly["polygon"])
    r = p["rallyPoints"]
    assert set(r) == RALLY_KEYS and r["version"] == 2 and all(len(pt) == 3 for pt in r["points"])


def test_plan_of_the_field_mission(tmp_path):
    out = tmp_path / "field.plan"
    r = _tuav("--mission", str(FIELD), "--out", str(out), "--home", HOME)
    assert r.returncode == 0, r.stderr
    p = json.loads(out.read_text())
    _check_structure(p)
    m = load_mission(FIELD)
    home = plan_cmd.parse_home(HOME)
    items = p["mission"]["items"]
    assert len(items) == m.grid.n_cells
    # every cell once; an rUAV's cell is a loiter of one step, the others plain waypoints
    cells = [grid.nearest_cell(load_mission(LOCAL), *grid.project_ne(home.lat_deg, home.lon_deg, it["params"][4],
                                                                     it["params"][5])) for it in items]
    assert sorted(cells) == list(range(m.grid.n_cells))
    for cell, it in zip(cells, items, strict=True):
        want = mavlink.MAV_CMD_NAV_LOITER_TIME if cell in m.ruav_cell_indices else mavlink.MAV_CMD_NAV_WAYPOINT
        assert it["command"] == want and it["params"][6] == pytest.approx(11.0)
    # the fence: the grid (30 m) plus 2 m each side, corners 2 m outside the grid's corners
    vertices = p["geoFence"]["polygons"][0]["polygon"]
    ring = [grid.project_ne(home.lat_deg, home.lon_deg, lat, lon) for lat, lon in vertices]
    assert [(round(n, 3), round(e, 3)) for n, e in ring] == [(-2.0, -2.0), (-2.0, 32.0), (32.0, 32.0), (32.0, -2.0)]
    assert p["rallyPoints"]["points"] == [[home.lat_deg, home.lon_deg, pytest.approx(11.0)]]


def test_local_mission_needs_home_and_then_matches_the_field_one(tmp_path):
    r = _tuav("--mission", str(LOCAL), "--out", str(tmp_path / "x.plan"))
    assert r.returncode == 2 and "Traceback" not in r.stderr and "--home" in r.stderr
    assert not (tmp_path / "x.plan").exists()
    assert _tuav("--mission", str(LOCAL), "--out", str(tmp_path / "local.plan"), "--home", HOME).returncode == 0
    assert _tuav("--mission", str(FIELD), "--out", str(tmp_path / "field.plan"), "--home", HOME).returncode == 0
    a, b = (json.loads((tmp_path / f).read_text()) for f in ("local.plan", "field.plan"))
    _check_structure(a)
    for x, y in zip(a["geoFence"]["polygons"][0]["polygon"], b["geoFence"]["polygons"][0]["polygon"], strict=True):
        assert math.isclose(x[0], y[0], abs_tol=1e-9) and math.isclose(x[1], y[1], abs_tol=1e-9)


@pytest.mark.parametrize("home", ["47.3,8.5", "95,8,400", "a,b,c"])
def test_bad_home_is_one_line_exit_2(tmp_path, home):
    r = _tuav("--mission", str(LOCAL), "--out", str(tmp_path / "x.plan"), "--home", home)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "--home" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_cli_process_exit_2_without_traceback(tmp_path):
    r = subprocess.run([sys.executable, "-m", "sim.cli", "plan", "--mission", str(LOCAL), "--out",
                        str(tmp_path / "x.plan")], check=False, capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "--home" in r.stderr
