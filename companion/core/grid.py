"""Grid, action table, battery levels and state encoding: the one definition of each rule.

Every user (trainer, evaluator, Gymnasium env, companion) calls these functions or the arrays
they build; nothing else re-derives them. See docs/model.md, "World", "Observation and state".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.core.errors import UserError

N_ACTIONS = 9
HOVER = 4



def action_of(dr: int, dc: int) -> int:
    """The action moving (dr, dc), each in {-1, 0, 1}: a = 3*(dr+1) + (dc+1); row = north, col = east.
    (Plain arithmetic, so the numba engine compiles this very function.)"""
    return 3 * (dr + 1) + (dc + 1)


ACTION_DELTAS: tuple[tuple[int, int], ...] = tuple(
    sorted(((dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1)), key=lambda d: action_of(*d)))
ACTION_NAMES: tuple[str, ...] = ("SW", "S", "SE", "W", "hover", "E", "NW", "N", "NE")
if ACTION_DELTAS[HOVER] != (0, 0) or len(ACTION_DELTAS) != N_ACTIONS:  # an import-time check, also under -O
    raise RuntimeError("the action table does not match action_of")


def cell_index(row: int, col: int, cols: int) -> int:
    """Cell (row, col) -> k = row*cols + col (plain arithmetic: the numba engine compiles it too)."""
    return row * cols + col


def centre_cell(rows: int, cols: int) -> int:
    """The grid's centre cell (the static baseline's), rounding towards the north-east on even sides."""
    return cell_index(rows // 2, cols // 2, cols)


def cell_rowcol(cell: int, cols: int) -> tuple[int, int]:
    return divmod(int(cell), cols)


def cell_centre_ne(cell: int, cols: int, cell_size_m: float) -> tuple[float, float]:
    """(north, east) of a cell centre in metres, origin at the grid's south-west corner."""
    r, c = cell_rowcol(cell, cols)
    return (r + 0.5) * cell_size_m, (c + 0.5) * cell_size_m


def apply_action(cell: int, action: int, rows: int, cols: int) -> int:
    """Cell reached by taking ``action`` in ``cell``; raises ValueError if it leaves the grid."""
    r, c = cell_rowcol(cell, cols)
    dr, dc = ACTION_DELTAS[action]
    nr, nc = r + dr, c + dc
    if not (0 <= nr < rows and 0 <= nc < cols):
        raise ValueError(f"action {action} ({ACTION_NAMES[action]}) leaves the grid from cell {cell}")
    return cell_index(nr, nc, cols)


def transition_table(rows: int, cols: int) -> np.ndarray:
    """int64 [cells, 9]: the next cell for each action, -1 where the action is unavailable."""
    table = np.full((rows * cols, N_ACTIONS), -1, dtype=np.int64)
    for cell in range(rows * cols):
        r, c = divmod(cell, cols)
        for a, (dr, dc) in enumerate(ACTION_DELTAS):
            if 0 <= r + dr < rows and 0 <= c + dc < cols:
                table[cell, a] = cell_index(r + dr, c + dc, cols)
    return table


def action_mask(cell: int, rows: int, cols: int) -> np.ndarray:
    """int8 [9]: 1 where the action is available in ``cell``."""
    return (transition_table(rows, cols)[cell] >= 0).astype(np.int8)


def battery_level(battery_wh: float, capacity_wh: float, levels: int, live: bool = True) -> int:
    """Observed level l = min(levels-1, floor(B / (capacity/levels))); 0 for an rUAV that has left."""
    if not live:
        return 0
    return int(min(levels - 1, max(0, np.floor(battery_wh / (capacity_wh / levels)))))


def n_states(n_cells: int, n_ruavs: int, levels: int) -> int:
    return n_cells * levels**n_ruavs


def state_index(cell: int, ruav_levels, levels: int) -> int:
    """s = cell * levels^n + sum_i l_i * levels^(n-1-i), rUAVs in config order."""
    s = int(cell)
    for lvl in ruav_levels:
        s = s * levels + int(lvl)
    return s


def decode_state(state: int, n_ruavs: int, levels: int) -> tuple[int, list[int]]:
    """Inverse of ``state_index``: (cell, levels in config order)."""
    lv = []
    s = int(state)
    for _ in range(n_ruavs):
        s, l_i = divmod(s, levels)
        lv.append(l_i)
    return s, lv[::-1]


def greedy_action(q_row: np.ndarray, mask: np.ndarray) -> int:
    """Argmax of Q over available actions; ties go to hover when available, else the lowest index."""
    q = np.where(np.asarray(mask) > 0, np.asarray(q_row, dtype=np.float64), -np.inf)
    best = q.max()
    if mask[HOVER] and q[HOVER] == best:
        return HOVER
    return int(np.flatnonzero(q == best)[0])


# ---------------------------------------------------------------- deployment mapping (MAVLink)


def cell_setpoint_ned(mission, cell: int) -> tuple[float, float, float]:
    """Local-NED position setpoint over ``cell``: x = n0 + north, y = e0 + east, z = -(alt + h)."""
    g, d = mission.grid, mission.deployment
    require_local(mission)
    north, east = cell_centre_ne(cell, g.cols, g.cell_size_m)
    return (d.origin_ned_m[0] + north, d.origin_ned_m[1] + east,
            -(d.ruav_altitude_m + mission.radio.separation_m))


def nearest_cell(mission, x_m: float, y_m: float) -> int:
    """The grid cell whose centre is nearest to local-NED (x, y), clamped onto the grid."""
    g, d = mission.grid, mission.deployment
    require_local(mission)
    r = int(np.clip(np.floor((x_m - d.origin_ned_m[0]) / g.cell_size_m), 0, g.rows - 1))
    c = int(np.clip(np.floor((y_m - d.origin_ned_m[1]) / g.cell_size_m), 0, g.cols - 1))
    return cell_index(r, c, g.cols)


def require_local(mission) -> None:
    if mission.deployment.origin_ned_m is None:
        raise UserError(f"{mission.source}: deployment.origin: a grid on the map has no place in local NED until the "
                        "autopilot's EKF origin places it (companion.core.grid.localise); this command takes "
                        "deployment.origin_ned_m")


# ---------------------------------------------------------------- the grid on the map
#
# The autopilots' local NED frame is a tangent plane at the EKF origin (GPS_GLOBAL_ORIGIN), and
# each autopilot maps latitude/longitude into it its own way:
# * PX4 (src/lib/geo/geo.cpp, MapProjection::project / reproject): the azimuthal equidistant
#   projection on a sphere of CONSTANTS_RADIUS_OF_EARTH = 6371000 m;
# * ArduPilot (AP_Common/Location.cpp, Location::get_distance_NE / offset): equirectangular, degE7
#   differences times LOCATION_SCALING_FACTOR (a sphere of 6378100 m), longitude scaled by the
#   cosine of the mean latitude.
# Over a grid tens of metres across the two agree to a few centimetres (the radii differ by 0.11 %).
# A mission's cells are placed on the map with PX4's projection about the grid's south-west corner
# (``cell_geodetic``); they are turned into an autopilot's local frame with that autopilot's own
# projection about its EKF origin (``cell_ned_from_origin``), so the vehicle flies to the latitude
# and longitude the mission means.

PROJECTIONS = ("px4", "ardupilot")
PX4_EARTH_RADIUS_M = 6371000.0        # PX4 CONSTANTS_RADIUS_OF_EARTH
ARDUPILOT_EARTH_RADIUS_M = 6378100.0  # ArduPilot RADIUS_OF_EARTH (LOCATION_SCALING_FACTOR's sphere)


@dataclass(frozen=True)
class GlobalOrigin:
    """An EKF origin as GPS_GLOBAL_ORIGIN gives it (degrees, metres AMSL)."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    @classmethod
    def from_message(cls, msg) -> GlobalOrigin:
        return cls(msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1e3)


def _ardupilot_lon_scale(lat_deg: float) -> float:
    return max(0.01, math.cos(math.radians(lat_deg)))  # ArduPilot's longitude_scale floor


def project_ne(ref_lat: float, ref_lon: float, lat: float, lon: float, projection: str = "px4") -> tuple[float, float]:
    """(north, east) metres of (lat, lon) from the reference point, as ``projection``'s autopilot computes them."""
    if projection == "px4":
        rl, rlon, la, lo = map(math.radians, (ref_lat, ref_lon, lat, lon))
        cos_dlon = math.cos(lo - rlon)
        arg = min(1.0, max(-1.0, math.sin(rl) * math.sin(la) + math.cos(rl) * math.cos(la) * cos_dlon))
        c = math.acos(arg)
        k = c / math.sin(c) if c > 0 else 1.0
        return (k * (math.cos(rl) * math.sin(la) - math.sin(rl) * math.cos(la) * cos_dlon) * PX4_EARTH_RADIUS_M,
                k * math.cos(la) * math.sin(lo - rlon) * PX4_EARTH_RADIUS_M)
    if projection == "ardupilot":
        m_per_deg = math.radians(1.0) * ARDUPILOT_EARTH_RADIUS_M
        dlon = (lon - ref_lon + 180.0) % 360.0 - 180.0
        return (lat - ref_lat) * m_per_deg, dlon * m_per_deg * _ardupilot_lon_scale((lat + ref_lat) / 2)
    raise ValueError(f"unknown projection {projection!r} (expected one of {', '.join(PROJECTIONS)})")


def reproject_ne(ref_lat: float, ref_lon: float, north_m: float, east_m: float,
                 projection: str = "px4") -> tuple[float, float]:
    """(lat, lon) of the point ``north_m``, ``east_m`` from the reference: the inverse of ``project_ne``."""
    if projection == "px4":
        rl, rlon = math.radians(ref_lat), math.radians(ref_lon)
        x, y = north_m / PX4_EARTH_RADIUS_M, east_m / PX4_EARTH_RADIUS_M
        c = math.hypot(x, y)
        if c == 0:
            return ref_lat, ref_lon
        sin_c, cos_c = math.sin(c), math.cos(c)
        lat = math.asin(min(1.0, max(-1.0, cos_c * math.sin(rl) + x * sin_c * math.cos(rl) / c)))
        lon = rlon + math.atan2(y * sin_c, c * math.cos(rl) * cos_c - x * math.sin(rl) * sin_c)
        return math.degrees(lat), (math.degrees(lon) + 180.0) % 360.0 - 180.0
    if projection == "ardupilot":
        m_per_deg = math.radians(1.0) * ARDUPILOT_EARTH_RADIUS_M
        dlat = north_m / m_per_deg
        # ArduPilot's Location::offset scales by the cosine at the mid latitude, as get_distance_NE does
        dlon = east_m / (m_per_deg * _ardupilot_lon_scale(ref_lat + dlat / 2))
        return ref_lat + dlat, (ref_lon + dlon + 180.0) % 360.0 - 180.0
    raise ValueError(f"unknown projection {projection!r} (expected one of {', '.join(PROJECTIONS)})")


def grid_offset_ne(mission, along_rows_m: float, along_cols_m: float) -> tuple[float, float]:
    """(north, east) metres from the grid's south-west corner of the point ``along_rows_m`` in the
    direction rows grow and ``along_cols_m`` in the direction columns grow (rotated by the heading)."""
    o = mission.deployment.origin
    h = math.radians(o.heading_deg) if o is not None else 0.0
    return (along_rows_m * math.cos(h) - along_cols_m * math.sin(h),
            along_rows_m * math.sin(h) + along_cols_m * math.cos(h))


def grid_outline(mission, margin_m: float = 0.0) -> list[tuple[float, float]]:
    """The grid's rectangle grown by ``margin_m``, as (north, east) offsets from its south-west
    corner: south-west, south-east, north-east, north-west (clockwise seen from above)."""
    g = mission.grid
    n, e = g.rows * g.cell_size_m + margin_m, g.cols * g.cell_size_m + margin_m
    return [grid_offset_ne(mission, r, c) for r, c in ((-margin_m, -margin_m), (-margin_m, e), (n, e), (n, -margin_m))]


def charging_altitude_m(mission) -> float:
    """The charger's altitude above home over a cell: the rUAVs' altitude plus the separation."""
    return mission.deployment.ruav_altitude_m + mission.radio.separation_m


def offset_geodetic(mission, north_m: float, east_m: float, home: GlobalOrigin | None = None,
                    projection: str = "px4") -> tuple[float, float]:
    """(lat, lon) of the point ``north_m``, ``east_m`` from the grid's south-west corner. A local
    mission (origin_ned_m) is placed with ``home`` taken as its EKF origin, with that autopilot's
    ``projection``."""
    o = mission.deployment.origin
    if o is not None:
        return reproject_ne(o.lat, o.lon, north_m, east_m, "px4")
    if home is None:
        raise ValueError(f"{mission.source}: a local mission (origin_ned_m) has no place on the map without a home")
    n0, e0 = mission.deployment.origin_ned_m
    return reproject_ne(home.lat_deg, home.lon_deg, n0 + north_m, e0 + east_m, projection)


def cell_geodetic(mission, cell: int, home: GlobalOrigin | None = None) -> tuple[float, float, float]:
    """(lat, lon, altitude above home) of the charger over ``cell`` (``home``: as in offset_geodetic)."""
    north, east = grid_offset_ne(mission, *cell_centre_ne(cell, mission.grid.cols, mission.grid.cell_size_m))
    return (*offset_geodetic(mission, north, east, home), charging_altitude_m(mission))


def cell_ned_from_origin(mission, cell: int, origin: GlobalOrigin, projection: str,
                         home_down_m: float = 0.0) -> tuple[float, float, float]:
    """Local-NED setpoint over ``cell`` of a geographic mission on an autopilot whose EKF origin is
    ``origin`` and which projects with ``projection`` ("px4" or "ardupilot"). ``home_down_m`` is
    home's z in that frame (HOME_POSITION.z; 0 where home is the EKF origin), since the altitude is
    above home."""
    lat, lon, alt = cell_geodetic(mission, cell)
    north, east = project_ne(origin.lat_deg, origin.lon_deg, lat, lon, projection)
    return north, east, home_down_m - alt


def localise(mission, origin: GlobalOrigin, projection: str):
    """The geographic mission as a local one for this EKF origin: ``origin_ned_m`` is where the
    grid's south-west corner lies in the autopilot's frame, so that every local-NED user
    (setpoints, nearest cell, the setpoint clamp) works unchanged. Only for a grid whose rows run
    north (heading 0): the local form has no rotation. A local mission comes back as it is."""
    o = mission.deployment.origin
    if o is None:
        return mission
    if abs((o.heading_deg + 180.0) % 360.0 - 180.0) > 1e-9:
        raise ValueError(f"{mission.source}: deployment.origin.heading_deg {o.heading_deg:g}: the local NED form "
                         "has no rotation; a rotated grid is flown through cell_ned_from_origin")
    n0, e0 = project_ne(origin.lat_deg, origin.lon_deg, o.lat, o.lon, projection)
    return mission.replace(section="deployment", origin_ned_m=(n0, e0))


def fence_polygon(mission, home: GlobalOrigin | None = None, projection: str = "px4") -> list[tuple[float, float]]:
    """The autopilot fence's inclusion polygon: the grid grown by ``failsafe.geofence_margin_m``
    (the companion's own setpoint clamp, companion.geofence), as (lat, lon) vertices clockwise from
    the south-west corner (``home``, ``projection``: as in offset_geodetic)."""
    return [offset_geodetic(mission, n, e, home, projection)
            for n, e in grid_outline(mission, mission.failsafe.geofence_margin_m)]
