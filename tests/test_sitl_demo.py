"""``tuav demo --autopilot-sitl``: the same end-to-end run and table as on the mock, on PX4 SIH and
ArduCopter SITL (short scenario-1 episodes: batteries 22.5/21.5/23.5 Wh, 1.8-4.2 min)."""

from __future__ import annotations

from pathlib import Path

import pytest

from sim.commands.demo import format_summary
from sim.e2e.demo import DemoOptions, run_demo
from tests.sitl_support import SINGLE_FLIGHT_HARVEST_TOL as HARVEST_TOL
from tests.sitl_support import require_sitl

ROOT = Path(__file__).resolve().parents[1]
BATTERIES = [22.5, 21.5, 23.5]
# PX4 SIH hovers ~0.3 m (median) off the setpoint, and at h = 1 m the Friis power falls fast with that
# offset (-24 % against the plain model here): on PX4 the comparison is with PX4's model, the mission
# with PX4 SIH's measured hover_error and transit (docs/model.md, "Hover error", "Transit"). ArduCopter
# hovers within ~0.02 m and scenario-1's policy seldom hops: the plain model.
MISSION = {"ardupilot": ROOT / "mission_configs" / "scenario-1.yaml",
           "px4": ROOT / "mission_configs" / "scenario-1-px4-sih.yaml"}


@pytest.mark.sitl
@pytest.mark.parametrize("autopilot,speedup", [("ardupilot", 10.0), ("px4", 5.0)])
def test_demo_on_real_autopilot_matches_simulation(tmp_path, autopilot, speedup):
    require_sitl(autopilot)
    out = run_demo(DemoOptions(mission_path=MISSION[autopilot], autopilot_sitl=autopilot, speedup=speedup,
                               batteries_wh=BATTERIES,
                               log_dir=tmp_path, timeout_s=240.0))
    text = format_summary(out)
    e2e, sim = out["e2e"], out["sim"]
    assert e2e["completed"], text
    assert out["run"]["sitl"]["ready"].startswith("READY")
    assert f"{autopilot} SITL" in text
    for a, b in zip(e2e["flying_time_min"], sim["flying_time_min"], strict=True):
        assert abs(a - b) <= 0.25, text
    gap = e2e["harvested_wh"] / sim["harvested_wh"] - 1.0
    assert abs(gap) <= HARVEST_TOL[autopilot], f"harvest gap {gap:+.1%}\n{text}"
    assert (tmp_path / f"{autopilot}-sitl.log").stat().st_size > 0
    kinds = [ev.get("event") for ev in e2e["events"] if ev.get("source") == "companion"]
    assert "landed" in kinds and "landing_unconfirmed" not in kinds, kinds  # waited on the landed state
    assert "limits_set" in kinds, kinds  # the mission's 12 m/s, 8 m/s2 taken by the autopilot, read back
