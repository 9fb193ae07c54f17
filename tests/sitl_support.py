"""pytest glue for the real autopilots (sim/standins/sitl.py): the ``sitl`` marker's skip reason."""

from __future__ import annotations

import pytest

from sim.standins.sitl import missing_reason


def require_sitl(autopilot: str) -> None:
    """Skip (never pass) a SITL test where the binaries or the privileges are missing."""
    why = missing_reason(autopilot)
    if why is not None:
        pytest.skip(f"SITL suite did not run: {why}")


# One flight, not the table: PX4 SIH's hover bias differs from boot to boot (-0.04 to +0.06 m vertical
# over 20 flights), so single PX4 flights scatter around its model: -6.0 to +5.4 % over the 15 PX4
# flights of `make sitl-accuracy` (results/sitl_accuracy.md, where the 5 % target is judged), -8.4 %
# once in a CI run beside a second PX4. 10 % keeps the check meaningful (the plain model is 14-28 % off on PX4).
SINGLE_FLIGHT_HARVEST_TOL = {"ardupilot": 0.10, "px4": 0.10}
