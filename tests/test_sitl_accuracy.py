"""A subset of ``make sitl-accuracy`` (results/sitl_accuracy.md has all 30 flights): scenario-2 on
ArduCopter SITL and scenario-3 on PX4 SIH, one short battery set each (~1.7 min of wall time).

Both policies hop between cells almost every step, so the plain model (the charger jumps, hovers
exactly) is 20-30 % above the real harvest; each autopilot's model (its measured ``transit`` and,
on PX4, ``hover_error`` blocks, docs/model.md) must be within 10 % (ArduCopter) or 15 % (PX4) for one
flight (the table's target on PX4 is 5 % for a scenario's five flights together; a single PX4 flight
scatters more: tests/sitl_support.py), closer than the plain model, and every rUAV's flying time
within 0.25 min.
"""

from __future__ import annotations

import pytest

from sim.e2e.sitl_accuracy import BATTERY_SETS, Flight, fly
from tests.sitl_support import SINGLE_FLIGHT_HARVEST_TOL as HARVEST_TOL
from tests.sitl_support import require_sitl


@pytest.mark.sitl
@pytest.mark.parametrize(("autopilot", "scenario"), [("ardupilot", 2), ("px4", 3)])
def test_short_mission_matches_the_autopilots_model(tmp_path, autopilot, scenario):
    require_sitl(autopilot)
    row = fly(Flight(autopilot, scenario, BATTERY_SETS[1]), tmp_path)
    assert row["completed"], row
    assert all(abs(d) <= 0.25 for d in row["flying_time_diff_min"]), row
    assert abs(row["harvest_gap"]) <= HARVEST_TOL[autopilot], row
    assert row["moves"] >= row["steps"] // 2, row  # the hops the model's transit term is about
    assert abs(row["harvest_gap_plain"]) > abs(row["harvest_gap"]), row
    assert (tmp_path / "demo.json").stat().st_size > 0
