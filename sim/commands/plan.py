"""``tuav plan --mission M --out FILE.plan [--home LAT,LON,ALT]``: the mission as a QGroundControl
``.plan`` (its JSON plan format: fileType "Plan", mission, geoFence, rallyPoints), so an operator
sees the grid on the map before the flight and can load the very fence the companion uploads.

What QGroundControl draws:
* ``geoFence``: one inclusion polygon, the grid plus ``failsafe.geofence_margin_m``
  (companion.core.grid.fence_polygon, the companion's fence).
* ``rallyPoints``: one point at the landing point, home (the take-off point the autopilot returns
  to), at the charging altitude.
* ``mission``: one waypoint over every cell centre, row by row in a serpentine (QGroundControl
  numbers them and joins them, which draws the grid), at the charging altitude above home. A cell
  holding an rUAV is a timed loiter (MAV_CMD_NAV_LOITER_TIME, one step long) rather than a plain
  waypoint, so it stands out in the item list. The mission is for looking at, not for flying: the
  companion flies the policy, not these items.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from companion.core import grid
from companion.core.errors import UserError
from companion.mavlink import mavlink

FIRMWARE = {"px4": mavlink.MAV_AUTOPILOT_PX4, "ardupilot": mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mission", required=True, metavar="YAML", help="the mission (either origin form)")
    p.add_argument("--out", required=True, metavar="FILE.plan", help="where to write the plan")
    p.add_argument("--home", default=None, metavar="LAT,LON,ALT",
                   help="the take-off point (degrees, metres AMSL): required for a local (origin_ned_m) mission, "
                        "whose NED origin it is taken to be; for a geographic one it defaults to the grid's "
                        "south-west corner at 0 m AMSL")
    p.add_argument("--firmware", choices=sorted(FIRMWARE), default="px4",
                   help="the plan's firmwareType (default px4)")


def parse_home(text: str) -> grid.GlobalOrigin:
    parts = text.split(",")
    try:
        lat, lon, alt = (float(x) for x in parts)
    except ValueError:
        raise UserError(f"--home: expected LAT,LON,ALT (three numbers), got {text!r}") from None
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise UserError(f"--home: latitude in [-90, 90] and longitude in [-180, 180] expected, got {text!r}")
    return grid.GlobalOrigin(lat, lon, alt)


def serpentine_cells(rows: int, cols: int) -> list[int]:
    """Every cell once, row by row, odd rows east to west (adjacent cells follow each other)."""
    return [grid.cell_index(r, c if r % 2 == 0 else cols - 1 - c, cols) for r in range(rows) for c in range(cols)]


def _item(seq: int, command: int, lat: float, lon: float, alt: float, param1: float = 0.0) -> dict:
    return {"type": "SimpleItem", "autoContinue": True, "command": command, "doJumpId": seq,
            "frame": mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, "params": [param1, 0, 0, None, lat, lon, alt]}


def build_plan(mission, home: grid.GlobalOrigin | None, firmware: str = "px4") -> dict:
    """The .plan document (a dict ready for json.dump)."""
    if mission.deployment.origin is None and home is None:
        raise UserError(f"{mission.source}: deployment.origin_ned_m places the grid in a local frame: give --home "
                        "LAT,LON,ALT, the point that frame starts from")
    if home is None:
        o = mission.deployment.origin
        home = grid.GlobalOrigin(o.lat, o.lon, 0.0)
    alt = grid.charging_altitude_m(mission)
    ruav_cells = set(mission.ruav_cell_indices)
    items = []
    for seq, cell in enumerate(serpentine_cells(mission.grid.rows, mission.grid.cols), start=1):
        lat, lon, _ = grid.cell_geodetic(mission, cell, home)
        if cell in ruav_cells:
            items.append(_item(seq, mavlink.MAV_CMD_NAV_LOITER_TIME, lat, lon, alt, param1=mission.step_s))
        else:
            items.append(_item(seq, mavlink.MAV_CMD_NAV_WAYPOINT, lat, lon, alt))
    speed = mission.deployment.max_speed_m_s
    return {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "tuav",
        "mission": {
            "version": 2,
            "firmwareType": FIRMWARE[firmware],
            "vehicleType": mavlink.MAV_TYPE_QUADROTOR,
            "cruiseSpeed": speed,
            "hoverSpeed": speed,
            "plannedHomePosition": [home.lat_deg, home.lon_deg, home.alt_m],
            "items": items,
        },
        "geoFence": {
            "version": 2,
            "polygons": [{"inclusion": True, "version": 1,
                          "polygon": [[lat, lon] for lat, lon in grid.fence_polygon(mission, home)]}],
            "circles": [],
        },
        "rallyPoints": {"version": 2, "points": [[home.lat_deg, home.lon_deg, alt]]},
    }


def run(args: argparse.Namespace) -> int:
    from companion.core.mission import load_mission

    mission = load_mission(args.mission)
    home = parse_home(args.home) if args.home is not None else None
    plan = build_plan(mission, home, args.firmware)
    out = Path(args.out)
    try:
        out.write_text(json.dumps(plan, indent=2) + "\n", encoding="utf-8")
    except OSError as e:
        raise UserError(f"--out {out}: cannot write: {e}") from None
    print(f"wrote {out}: fence of {len(plan['geoFence']['polygons'][0]['polygon'])} vertices, "
          f"{len(plan['mission']['items'])} cells, 1 rally point")
    return 0
