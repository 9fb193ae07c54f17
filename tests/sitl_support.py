"""pytest glue for the real autopilots (sim/standins/sitl.py): the ``sitl`` marker's skip reason."""

from __future__ import annotations

import pytest

from sim.standins.sitl import missing_reason


def require_sitl(autopilot: str) -> None:
    """Skip (never pass) a SITL test where the binaries or the privileges are missing."""
    why = missing_reason(autopilot)
    if why is not None:
        pytest.skip(f"SITL suite did not run: {why}")


# One flight, not the table, and in a test run that flies two SITLs at once on two cores. PX4 SIH's
# hops between cells scatter (a diagonal hop costs 3.6 s of harvest on average, sd 1.7 s from hop to
# hop), so single PX4 flights scatter around its model: -6.1 to +4.9 % over the 15 calibration
# flights of 2026-12-19, and once -11.4 % (scenario-3, against the earlier five-flight calibration)
# in a CI run beside a second PX4. `make sitl-accuracy` judges the model's 5 % on each scenario's five
# flights together (results/sitl_accuracy.md). 15 % keeps the single-flight check meaningful: the
# plain model is 18-33 % off on PX4; ArduCopter hovers within 0.02 m and its hops do not scatter.
SINGLE_FLIGHT_HARVEST_TOL = {"ardupilot": 0.10, "px4": 0.15}
