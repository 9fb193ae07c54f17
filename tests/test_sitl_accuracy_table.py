"""``make sitl-accuracy``'s verdicts without flying (sim/e2e/sitl_accuracy.py): a flight against the
model at 10 %, a scenario's flights together at 10 % (ArduCopter) or 5 % (PX4)."""

from __future__ import annotations

import pytest

from sim.e2e.sitl_accuracy import FLIGHT_HARVEST_TOL, HARVEST_TOL, all_passed, format_table, scenario_totals


def _row(autopilot, scenario, e2e, model, passed=True):
    return {"scenario": f"scenario-{scenario}", "autopilot": autopilot, "batteries": [22.0, 22.0, 22.0],
            "completed": True, "passed": passed, "flying_time_e2e_min": [1.0] * 3,
            "flying_time_model_min": [1.0] * 3, "flying_time_diff_min": [0.0] * 3,
            "harvest_e2e_wh": e2e, "harvest_model_wh": model, "harvest_plain_wh": model * 1.3,
            "harvest_gap": e2e / model - 1.0, "harvest_gap_plain": e2e / (model * 1.3) - 1.0,
            "moves": 5, "steps": 12, "speedup": 5.0, "wall_s": 60.0, "log_dir": "-"}


def test_a_scenario_is_judged_on_its_flights_together():
    # PX4: single flights -6 % and +4 % (each within the flight's 10 %): together -1 %, within 5 %
    rows = [_row("px4", 3, 0.94, 1.0), _row("px4", 3, 1.04, 1.0)]
    (t,) = scenario_totals(rows)
    assert t["harvest_gap"] == pytest.approx(-0.01) and t["passed"] and t["flights_passed"] == 2
    assert all_passed(rows)
    # both 6 % low: each flight passes at 10 %, the scenario fails PX4's 5 % (not ArduCopter's 10 %)
    low = [_row("px4", 3, 0.94, 1.0), _row("px4", 3, 0.94, 1.0)]
    assert not scenario_totals(low)[0]["passed"] and not all_passed(low)
    assert scenario_totals([{**r, "autopilot": "ardupilot"} for r in low])[0]["passed"]
    assert HARVEST_TOL == {"ardupilot": 0.10, "px4": 0.05} and FLIGHT_HARVEST_TOL == 0.10


def test_a_failed_or_unflown_flight_fails_its_scenario():
    rows = [_row("px4", 1, 1.0, 1.0), _row("px4", 1, 1.0, 1.0, passed=False)]
    assert not scenario_totals(rows)[0]["passed"]
    unflown = [_row("px4", 1, 1.0, 1.0), {"scenario": "scenario-1", "autopilot": "px4", "batteries": [1, 1, 1],
                                          "completed": False, "passed": False, "not_flown": "no SITL"}]
    t = scenario_totals(unflown)[0]
    assert not t["passed"] and t["flights"] == 2 and not all_passed(unflown)


def test_the_table_has_every_scenario_total_and_every_flight():
    rows = [_row("ardupilot", 2, 0.97, 1.0), _row("px4", 3, 0.94, 1.0), _row("px4", 3, 1.04, 1.0)]
    text = format_table(rows, "now", 60.0)
    assert "| scenario-3 | px4 | 2 of 2 | 1.9800 | 2.0000 | -1.0 % | 5% | PASS |" in text
    assert "| scenario-2 | ardupilot | 1 of 1 |" in text
    assert text.count("| PASS | +0.000, +0.000, +0.000 |") == 3
