"""The geographic mission flies as its local twin: ``tuav demo`` with scenario-1-field.yaml (the grid
placed from the mock's EKF origin, the fence uploaded before arming and removed after landing)
takes the same decisions, cell for cell, as scenario-1.yaml from the same batteries."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sim.e2e.demo import DemoOptions, run_demo

ROOT = Path(__file__).resolve().parents[1]
BATTERIES_WH = [21.5, 22.5, 23.5]


def _decisions(log_dir: Path) -> list[tuple]:
    recs = [json.loads(line) for line in (log_dir / "companion" / "flight_log.jsonl").read_text().splitlines()]
    return [(r["k"], r["cell"], r["action"], r["target_cell"], tuple(r["levels"]))
            for r in recs if r.get("type") == "decision"]


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_geographic_mission_decides_as_its_local_twin(tmp_path, flavour):
    outs = {}
    for name in ("scenario-1", "scenario-1-field"):
        outs[name] = run_demo(DemoOptions(mission_path=ROOT / "mission_configs" / f"{name}.yaml", flavour=flavour,
                                          seed=0, batteries_wh=BATTERIES_WH, log_dir=tmp_path / name))
        assert outs[name]["e2e"]["completed"], name
    local, field = _decisions(tmp_path / "scenario-1"), _decisions(tmp_path / "scenario-1-field")
    assert local and field == local
    assert outs["scenario-1-field"]["e2e"]["flying_time_min"] == outs["scenario-1"]["e2e"]["flying_time_min"]
    events = [e.get("event") for e in outs["scenario-1-field"]["e2e"]["events"] if e.get("source") == "companion"]
    assert "grid_placed" in events and "fence_after_flight" in events
