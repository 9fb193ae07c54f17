"""The mock vehicle's geofence: the MAVLink mission protocol for MAV_MISSION_TYPE_FENCE (upload,
download, clear), the fence parameters of each flavour, the breach check with the flavour's action
and words, and the GEOFENCE bits of SYS_STATUS. A mixin of
:class:`sim.standins.mock_vehicle.vehicle.MockVehicle`.

As the autopilots do it (their source):
* ArduPilot (AC_Fence): FENCE_ENABLE turns the fence on; FENCE_TYPE is a bitmask (1 max altitude,
  2 circle about home, 4 polygons, 8 min altitude, not modelled); FENCE_ACTION 0 report only,
  1 RTL (else land), 2 land, 3 SmartRTL (here RTL), 4 brake (here land), 5 SmartRTL or land (here
  RTL). A new breach says "<fences> breached" (NOTICE, ``print_fence_message``); on the ground an
  acting fence disarms instead. SYS_STATUS (GCS_Common): GEOFENCE present when a configured fence
  type exists (a polygon only once uploaded), enabled when present, FENCE_ENABLE set and the action
  not report-only, healthy unless breached.
* PX4 (navigator geofence, commander geofenceCheck): an uploaded polygon, GF_MAX_HOR_DIST and
  GF_MAX_VER_DIST (0: off) are checked while armed; GF_ACTION 0 none, 1 warning, 2 Hold, 3 Return,
  4 terminate (here: disarm), 5 Land; the words are geofenceCheck's ("Geofence: approaching or
  outside geofence", CRITICAL). PX4's SYS_STATUS stream sets no GEOFENCE bit at all (no health
  component maps to it), and neither does the mock.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

from companion.mavlink import mavlink

FENCE = mavlink.MAV_MISSION_TYPE_FENCE
INCLUSION = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
EXCLUSION = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
GLOBAL_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT,
                           mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
MAX_FENCE_ITEMS = 100  # (D) the mock's fence storage

AP_MAX_ALT, AP_CIRCLE, AP_POLYGON = 1, 2, 4
AP_FENCE_NAMES = ((AP_MAX_ALT, "Max Alt"), (AP_CIRCLE, "Circle"), (AP_POLYGON, "Polygon"))
PX4_POLYGON, PX4_MAX_ALT, PX4_MAX_DIST = 1, 2, 4
PX4_TEXTS = {PX4_POLYGON: "Geofence: approaching or outside geofence",
             PX4_MAX_ALT: "Geofence: exceeding maximum altitude above Home",
             PX4_MAX_DIST: "Geofence: exceeding maximum distance to Home"}


@dataclass(frozen=True)
class FenceItem:
    command: int
    frame: int
    param1: float  # a polygon vertex: the polygon's vertex count
    lat_e7: int
    lon_e7: int
    alt: float


def ardupilot_fence_names(bits: int) -> str:
    """AC_Fence::get_fence_names: "Polygon fence", "Max Alt and Polygon fences", ..."""
    names = [n for b, n in AP_FENCE_NAMES if bits & b]
    text = names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]
    return text + (" fences" if len(names) > 1 else " fence")


def _statustext(severity: int, text: str):
    return mavlink.MAVLink_statustext_message(severity, text.encode()[:50])


def inside_polygon(x: float, y: float, ring: list[tuple[float, float]]) -> bool:
    """Even-odd rule (crossings of a ray towards +y)."""
    inside = False
    n = len(ring)
    for i in range(n):
        (x1, y1), (x2, y2) = ring[i], ring[(i + 1) % n]
        if (x1 > x) != (x2 > x) and y < y1 + (x - x1) * (y2 - y1) / (x2 - x1):
            inside = not inside
    return inside


class FenceMixin:
    def _fence_init(self) -> None:
        self.fence_items: list[FenceItem] = []
        self._upload: dict | None = None  # {"count", "items", "peer"} while a fence upload runs
        self.fence_breaches = 0           # flavour's breach bits, latched until back inside
        self.outbox: list = []            # unsolicited messages (STATUSTEXT) for the server to send

    def take_outbox(self) -> list:
        out, self.outbox = self.outbox, []
        return out

    # ----------------------------------------------------------------- geometry
    def fence_polygons(self) -> list[tuple[int, list[tuple[float, float]]]]:
        """(command, ring in local NED (x, y)) of each stored polygon."""
        out, i = [], 0
        items = self.fence_items
        while i < len(items):
            n = int(items[i].param1)
            ring = [self.local_of(it.lat_e7, it.lon_e7) for it in items[i:i + n]]
            out.append((items[i].command, ring))
            i += n
        return out

    def _outside_polygons(self) -> bool:
        return self.outside_polygons(self.kin.pos[0], self.kin.pos[1])

    def outside_polygons(self, x: float, y: float) -> bool:
        """Is local-NED (x, y) outside an inclusion polygon or inside an exclusion one?"""
        for command, ring in self.fence_polygons():
            inside = inside_polygon(x, y, ring)
            if (command == INCLUSION and not inside) or (command == EXCLUSION and inside):
                return True
        return False

    def rejects_destination(self, x: float, y: float) -> bool:
        """ArduCopter's GUIDED refuses a position target outside an enabled polygon fence
        (ModeGuided::set_destination: check_destination_within_fence); PX4 takes it and acts on the
        breach when the vehicle gets there."""
        p = self.params
        if self.fl.is_px4 or int(p.get("FENCE_ENABLE")) != 1 or not int(p.get("FENCE_TYPE")) & AP_POLYGON:
            return False
        return self.outside_polygons(x, y)

    def _alt_above_home(self) -> float:
        return self.home[2] - self.kin.pos[2]

    # ----------------------------------------------------------------- SYS_STATUS
    def geofence_status_bits(self) -> tuple[bool, bool, bool]:
        """(present, enabled, healthy) of MAV_SYS_STATUS_GEOFENCE as the flavour reports them."""
        if self.fl.is_px4:
            return False, False, False
        p = self.params
        types = int(p.get("FENCE_TYPE"))
        present = bool(types & (AP_MAX_ALT | AP_CIRCLE)) or bool(types & AP_POLYGON and self.fence_items)
        enabled = present and int(p.get("FENCE_ENABLE")) == 1 and int(p.get("FENCE_ACTION")) != 0
        return present, enabled, not (present and self.fence_breaches)

    # ----------------------------------------------------------------- the check (every physics step)
    def _breaches_now(self) -> int:
        p = self.params
        if self.fl.is_px4:
            bits = PX4_POLYGON if self.fence_items and self._outside_polygons() else 0
            ver, hor = p.get("GF_MAX_VER_DIST"), p.get("GF_MAX_HOR_DIST")
            if ver > 0 and self._alt_above_home() > ver:
                bits |= PX4_MAX_ALT
            if hor > 0 and math.hypot(self.kin.pos[0] - self.home[0], self.kin.pos[1] - self.home[1]) > hor:
                bits |= PX4_MAX_DIST
            return bits
        if int(p.get("FENCE_ENABLE")) != 1:
            return 0
        types, bits = int(p.get("FENCE_TYPE")), 0
        if types & AP_MAX_ALT and self._alt_above_home() > p.get("FENCE_ALT_MAX"):
            bits |= AP_MAX_ALT
        if types & AP_CIRCLE and math.hypot(self.kin.pos[0] - self.home[0],
                                            self.kin.pos[1] - self.home[1]) > p.get("FENCE_RADIUS"):
            bits |= AP_CIRCLE
        if types & AP_POLYGON and self.fence_items and self._outside_polygons():
            bits |= AP_POLYGON
        return bits

    def _check_fence(self, now_s: float) -> None:
        if not self.armed:
            self.fence_breaches = 0
            return
        bits = self._breaches_now()
        new = bits & ~self.fence_breaches
        self.fence_breaches = bits
        if not new:
            return
        if self.fl.is_px4:
            self._px4_breach(new, now_s)
        else:
            self._ardupilot_breach(new, now_s)

    def _ardupilot_breach(self, new: int, now_s: float) -> None:
        self.outbox.append(_statustext(mavlink.MAV_SEVERITY_NOTICE, f"{ardupilot_fence_names(new)} breached"))
        action = int(self.params.get("FENCE_ACTION"))
        self.events("fence_breach", now_s, fences=ardupilot_fence_names(new), action=action)
        if action == 0:
            return
        if not self.in_air:
            self._disarm(now_s, reason="fence breach on the ground")
        elif action in (1, 3, 5):
            self._set_mode(self.fl.rtl_mode, now_s, reason="fence breach")
        else:
            self._set_mode(self.fl.land_mode, now_s, reason="fence breach")

    def _px4_breach(self, new: int, now_s: float) -> None:
        action = int(self.params.get("GF_ACTION"))
        if action == 0:
            return
        for bit, text in PX4_TEXTS.items():
            if new & bit:
                self.outbox.append(_statustext(mavlink.MAV_SEVERITY_CRITICAL, text))
        self.events("fence_breach", now_s, fences=[PX4_TEXTS[b] for b in PX4_TEXTS if new & b], action=action)
        mode = {2: "LOITER", 3: self.fl.rtl_mode, 5: self.fl.land_mode}.get(action)
        if action == 4:
            self._disarm(now_s, reason="fence breach: flight termination")
        elif mode is not None and self.in_air:
            self._set_mode(mode, now_s, reason="fence breach")
            self.failsafe_active = True  # PX4's failsafe framework took it: HEARTBEAT CRITICAL

    # ----------------------------------------------------------------- the mission protocol
    def _mission_ack(self, msg, result: int, mission_type: int = FENCE):
        return mavlink.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(), result, mission_type)

    def _on_mission_count(self, msg, now_s):
        if not self.for_me(msg.target_system, msg.target_component):
            return []
        mtype = getattr(msg, "mission_type", 0)
        if mtype != FENCE:
            return [self._mission_ack(msg, mavlink.MAV_MISSION_UNSUPPORTED, mtype)]
        if msg.count == 0:
            self.set_fence([], now_s)
            return [self._mission_ack(msg, mavlink.MAV_MISSION_ACCEPTED)]
        if msg.count > MAX_FENCE_ITEMS:
            return [self._mission_ack(msg, mavlink.MAV_MISSION_NO_SPACE)]
        if self.cfg.faults.refuse_fence:
            self.events("fault_refuse_fence", now_s, count=msg.count)
            return [self._mission_ack(msg, mavlink.MAV_MISSION_DENIED)]
        self._upload = {"count": msg.count, "items": [], "peer": (msg.get_srcSystem(), msg.get_srcComponent())}
        return [self._request(0)]

    def _request(self, seq: int):
        sysid, compid = self._upload["peer"]
        return mavlink.MAVLink_mission_request_int_message(sysid, compid, seq, FENCE)

    def _on_mission_item_int(self, msg, now_s):
        if not self.for_me(msg.target_system, msg.target_component) or getattr(msg, "mission_type", 0) != FENCE:
            return []
        up = self._upload
        if up is None:
            return [self._mission_ack(msg, mavlink.MAV_MISSION_OPERATION_CANCELLED)]
        expected = len(up["items"])
        if msg.seq != expected:
            return [self._request(expected)]  # a lost or repeated item: ask again for the one due
        up["items"].append(FenceItem(msg.command, msg.frame, msg.param1, msg.x, msg.y, msg.z))
        if len(up["items"]) < up["count"]:
            return [self._request(expected + 1)]
        self._upload = None
        result = self._validate(up["items"])
        if result == mavlink.MAV_MISSION_ACCEPTED:
            self.set_fence(up["items"], now_s)
        else:
            self.events("fence_refused", now_s, result=mavlink.enums["MAV_MISSION_RESULT"][result].name)
        return [self._mission_ack(msg, result)]

    @staticmethod
    def _validate(items: list[FenceItem]) -> int:
        i = 0
        while i < len(items):
            it = items[i]
            if it.command not in (INCLUSION, EXCLUSION):
                return mavlink.MAV_MISSION_UNSUPPORTED
            n = int(it.param1) if math.isfinite(it.param1) else 0
            if n < 3 or i + n > len(items):
                return mavlink.MAV_MISSION_INVALID_PARAM1
            for v in items[i:i + n]:
                if v.command != it.command or int(v.param1) != n:
                    return mavlink.MAV_MISSION_INVALID_PARAM1
                if v.frame not in GLOBAL_FRAMES:
                    return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
                if not -900_000_000 <= v.lat_e7 <= 900_000_000:
                    return mavlink.MAV_MISSION_INVALID_PARAM5_X
                if not -1_800_000_000 <= v.lon_e7 <= 1_800_000_000:
                    return mavlink.MAV_MISSION_INVALID_PARAM6_Y
            i += n
        return mavlink.MAV_MISSION_ACCEPTED

    def set_fence(self, items: list[FenceItem], now_s: float) -> None:
        self.fence_items = list(items)
        self.events("fence_stored", now_s, items=len(items))

    def _on_mission_request_list(self, msg, now_s):
        if not self.for_me(msg.target_system):
            return []
        mtype = getattr(msg, "mission_type", 0)
        count = len(self.fence_items) if mtype == FENCE else 0
        return [mavlink.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), count, mtype)]

    def _on_mission_request_int(self, msg, now_s):
        if not self.for_me(msg.target_system) or getattr(msg, "mission_type", 0) != FENCE:
            return []
        if not 0 <= msg.seq < len(self.fence_items):
            return [self._mission_ack(msg, mavlink.MAV_MISSION_INVALID_SEQUENCE)]
        it = self.fence_items[msg.seq]
        return [mavlink.MAVLink_mission_item_int_message(
            msg.get_srcSystem(), msg.get_srcComponent(), msg.seq, it.frame, it.command, 0, 1, it.param1, 0, 0, 0,
            it.lat_e7, it.lon_e7, it.alt, FENCE)]

    def _on_mission_clear_all(self, msg, now_s):
        if not self.for_me(msg.target_system):
            return []
        mtype = getattr(msg, "mission_type", 0)
        if mtype in (FENCE, mavlink.MAV_MISSION_TYPE_ALL):
            self.set_fence([], now_s)
        return [self._mission_ack(msg, mavlink.MAV_MISSION_ACCEPTED, mtype)]

    fence_handlers: ClassVar[dict[str, Callable]] = {
        "MISSION_COUNT": _on_mission_count,
        "MISSION_ITEM_INT": _on_mission_item_int,
        "MISSION_REQUEST_LIST": _on_mission_request_list,
        "MISSION_REQUEST_INT": _on_mission_request_int,
        "MISSION_REQUEST": _on_mission_request_int,  # the float-item request; answered with the INT item
        "MISSION_CLEAR_ALL": _on_mission_clear_all,
    }
