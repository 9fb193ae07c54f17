"""The geographic mission on both SITLs (their home at its corner): the companion places the grid
from the autopilot's EKF origin, uploads the fence before arming and removes it after landing, and
flies scenario-1's cells: every decision's setpoint is the local mission's setpoint of its cell."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from companion.core import grid
from companion.core.mission import load_mission
from sim.e2e.demo import DemoOptions, run_demo
from tests.sitl_support import require_sitl

ROOT = Path(__file__).resolve().parents[1]
BATTERIES_WH = [21.5, 22.5, 23.5]
# the EKF origin is where the first GPS fix put it, not exactly home: 0.13 m (PX4 SIH) and 0.50 m
# (ArduCopter SITL) off, measured; the grid moves with it, as it would on a field
PLACED_WITHIN_M = 1.0


@pytest.mark.sitl
@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_geographic_mission_flies_scenario_1s_cells(tmp_path, autopilot):
    require_sitl(autopilot)
    out = run_demo(DemoOptions(mission_path=ROOT / "mission_configs" / "scenario-1-field.yaml",
                               autopilot_sitl=autopilot, batteries_wh=BATTERIES_WH, log_dir=tmp_path))
    assert out["e2e"]["completed"], out["e2e"].get("failure")
    events = {e["event"]: e for e in out["e2e"]["events"] if e.get("source") == "companion"}
    n0, e0 = events["grid_placed"]["origin_ned_m"]
    assert math.hypot(n0, e0) < PLACED_WITHIN_M
    assert events["fence_after_flight"]["status"] == "PASS"
    local = load_mission(ROOT / "mission_configs" / "scenario-1.yaml")
    recs = [json.loads(line) for line in (tmp_path / "companion" / "flight_log.jsonl").read_text().splitlines()]
    decisions = [r for r in recs if r.get("type") == "decision"]
    assert decisions
    for d in decisions:
        want = grid.cell_setpoint_ned(local, d["target_cell"])
        assert math.dist(d["setpoint_ned"], (want[0] + n0, want[1] + e0, want[2])) < 1e-2, d
        assert math.hypot(d["setpoint_ned"][0] - want[0], d["setpoint_ned"][1] - want[1]) < PLACED_WITHIN_M
