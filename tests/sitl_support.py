"""pytest glue for the real autopilots (sim/standins/sitl.py): the ``sitl`` marker's skip reason."""

from __future__ import annotations

import pytest

from sim.standins.sitl import missing_reason


def require_sitl(autopilot: str) -> None:
    """Skip (never pass) a SITL test where the binaries or the privileges are missing."""
    why = missing_reason(autopilot)
    if why is not None:
        pytest.skip(f"SITL suite did not run: {why}")
