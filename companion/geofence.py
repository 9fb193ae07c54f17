"""Geofence: every setpoint the companion sends lies inside the grid (+ margin) and an altitude band.

Box in the local NED frame: north in ``[n0 - margin, n0 + rows*L + margin]``, east likewise, and
altitude ``-z`` in ``[failsafe.altitude_min_m, failsafe.altitude_max_m]``. A setpoint outside is
never sent; it is clamped onto the box and the clamp is reported so the caller can log it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.core import grid


@dataclass(frozen=True)
class Geofence:
    north_min_m: float
    north_max_m: float
    east_min_m: float
    east_max_m: float
    alt_min_m: float
    alt_max_m: float

    @classmethod
    def for_mission(cls, mission) -> Geofence:
        g, d, f = mission.grid, mission.deployment, mission.failsafe
        grid.require_local(mission)
        n0, e0 = d.origin_ned_m
        m = f.geofence_margin_m
        return cls(n0 - m, n0 + g.rows * g.cell_size_m + m, e0 - m, e0 + g.cols * g.cell_size_m + m,
                   f.altitude_min_m, f.altitude_max_m)

    def contains(self, x_m: float, y_m: float, z_m: float) -> bool:
        return (self.north_min_m <= x_m <= self.north_max_m and self.east_min_m <= y_m <= self.east_max_m
                and self.alt_min_m <= -z_m <= self.alt_max_m)

    def clamp(self, x_m: float, y_m: float, z_m: float) -> tuple[tuple[float, float, float], bool]:
        """(setpoint inside the fence, whether it had to be moved). NaN maps to the fence centre."""
        def c(v: float, lo: float, hi: float) -> float:
            if not math.isfinite(v):
                return 0.5 * (lo + hi) if math.isnan(v) else (hi if v > 0 else lo)
            return min(hi, max(lo, v))

        x = c(x_m, self.north_min_m, self.north_max_m)
        y = c(y_m, self.east_min_m, self.east_max_m)
        alt = c(-z_m, self.alt_min_m, self.alt_max_m)
        out = (x, y, -alt)
        moved = out != (x_m, y_m, z_m)
        return out, moved
