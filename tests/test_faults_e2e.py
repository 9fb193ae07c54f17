"""The fault runs through ``tuav demo`` (mock vehicle + emulator + companion), short episodes.

The mission is scenario-1 with initial batteries in [22, 27] Wh (episodes of 2-8 min, same policy
fingerprint), at speed-up 40 (the blackout run: [22, 24] Wh at speed-up 10; the override run:
[22, 22.5] Wh at speed-up 5); the fault times are scaled down to fit. The checks are those of
``make faults`` (sim/e2e/fault_runs.py).
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from companion.core.mission import load_mission
from sim.e2e.fault_runs import fault_runs

ROOT = Path(__file__).resolve().parents[1]
SEED = 1
SPEEDUP = 40.0


def _mission(tmp_path: Path, hi_wh: float) -> Path:
    data = yaml.safe_load((ROOT / "mission_configs" / "scenario-1.yaml").read_text())
    data["battery"]["init_range_wh"] = [22.0, hi_wh]
    p = tmp_path / "scenario-1-faults.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


@pytest.fixture
def mission_path(tmp_path) -> Path:
    return _mission(tmp_path, 27.0)


def _run(mission_path, only, **kw):
    """The fault runs, once each: the demo runs in lockstep, so a busy machine slows a run down but
    cannot change its outcome (no rerun)."""
    rows = fault_runs(mission_path, seed=SEED, speedup=SPEEDUP, blackout_at_s=40.0, override_at_s=60.0,
                      attack_from_s=30.0, only=only, **kw)
    return {r["name"]: r for r in rows}


def test_loss_and_latency_complete_close_to_the_clean_run(mission_path):
    rows = _run(mission_path, ("clean", "loss"))
    assert rows["clean"]["ok"], rows["clean"]["detail"]
    r = rows["loss + latency"]
    assert r["ok"], r["detail"]
    stats = r["out"]["run"]["mock_stats"]["faults"]
    assert stats["dropped_in"] + stats["dropped_out"] > 0  # the fault really was applied


def test_blackout_fails_safe_then_resumes_and_completes(tmp_path):
    # shorter episodes: the blackout run is the longest
    r = _run(_mission(tmp_path, 24.0), ("blackout",))["3 s blackout"]
    assert r["ok"], r["detail"]
    assert any(e.get("event") == "fault_blackout_start" for e in r["out"]["e2e"]["events"])


def test_pilot_override_stops_commanding_and_is_reported(tmp_path):
    # The check allows one HEARTBEAT (1 vehicle s) from the override to the report: in lockstep no
    # scheduling stall can stretch it. The companion watches on to the episode's end, so the
    # episodes are short ([22, 22.5] Wh: about 2 min).
    r = _run(_mission(tmp_path, 22.5), ("override",))["pilot override"]
    assert r["ok"], r["detail"]
    assert r["out"]["e2e"]["completed"] is False  # the pilot has the vehicle: not a completed mission


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_unsigned_intruder_is_ignored_with_signing_on(mission_path, flavour):
    r = _run(mission_path, ("intruder",), flavour=flavour)["signing + unsigned intruder"]
    assert r["ok"], r["detail"]
    inj = r["out"]["run"]["injector"]
    assert inj["sent_to_vehicle"] > 20 and inj["sent_to_companion"] > 5
    margin_m = load_mission(mission_path).failsafe.geofence_margin_m
    assert margin_m >= r["out"]["e2e"]["charger_track"]["max_outside_grid_m"]
