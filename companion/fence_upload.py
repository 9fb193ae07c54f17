"""The autopilot's own geofence, before arming and after landing: the mission's ``fence`` section.

Before arming (``install``): read the autopilot's fence and fence parameters as they are (to put
them back after the flight), upload the mission's fence with the MAVLink mission protocol
(MAV_MISSION_TYPE_FENCE: one inclusion polygon, MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION items),
read it back and compare it vertex by vertex, then set and read back the flavour's parameters:

* ArduPilot: FENCE_TYPE 5 (max altitude and polygon), FENCE_ALT_MAX = ``failsafe.altitude_max_m``,
  FENCE_ACTION (rtl 1 "RTL or land", land 2, report 0), FENCE_ENABLE 1;
* PX4: GF_MAX_VER_DIST = ``failsafe.altitude_max_m``, GF_ACTION (rtl 3 Return, land 5, report 1
  warning).

Any failure is a ``FenceResult`` with ``ok`` False and the reason: the companion refuses to arm.
After landing (``after_flight``): ``restore`` puts back the fence items and parameters read before,
``remove`` clears the polygon and puts back the parameters, ``keep`` leaves the mission's fence.

Everything goes through an exchange with ``target`` (system, component), ``send(msg)`` and
``receive(types, timeout_s, pred)`` (``LinkExchange`` over the companion's Link; the pilot may pass
its own loop's). Each round trip
waits ``failsafe.command_timeout_s`` and is resent ``failsafe.command_retries`` times, like a command.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from companion import autopilot as ap
from companion import autopilot_params
from companion.core import grid
from companion.mavlink import mavlink, text_field
from companion.waiting import wait_readable

FENCE = mavlink.MAV_MISSION_TYPE_FENCE
INCLUSION = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
AP_FENCE_ACTION = {"rtl": 1, "land": 2, "report": 0}
PX4_GF_ACTION = {"rtl": 3, "land": 5, "report": 1}
AP_TYPE_ALT_MAX_POLYGON = 5


@dataclass(frozen=True)
class Vertex:
    """A fence item as it travels (MISSION_ITEM_INT)."""

    command: int
    param1: float
    lat_e7: int
    lon_e7: int
    frame: int = mavlink.MAV_FRAME_GLOBAL_INT
    alt: float = 0.0

    def key(self) -> tuple:
        """What must come back as sent (an autopilot may change the frame or the unused altitude)."""
        return self.command, int(self.param1), self.lat_e7, self.lon_e7


@dataclass
class Saved:
    """The autopilot's fence before the mission's: put back after the flight."""

    items: list[Vertex] = field(default_factory=list)
    params: dict[str, tuple[float, int]] = field(default_factory=dict)  # name -> (value, MAV_PARAM_TYPE)


@dataclass(frozen=True)
class FenceResult:
    ok: bool
    reason: str
    saved: Saved | None = None


def fence_params(mission, flavour: str) -> dict[str, float]:
    """The flavour's fence parameters for the mission (values as numbers)."""
    action = mission.fence.action
    if flavour == ap.PX4:
        return {"GF_MAX_VER_DIST": mission.failsafe.altitude_max_m, "GF_ACTION": PX4_GF_ACTION[action]}
    return {"FENCE_TYPE": AP_TYPE_ALT_MAX_POLYGON, "FENCE_ALT_MAX": mission.failsafe.altitude_max_m,
            "FENCE_ACTION": AP_FENCE_ACTION[action], "FENCE_ENABLE": 1}


def polygon_items(mission, flavour: str, ekf_origin: grid.GlobalOrigin | None = None) -> list[Vertex]:
    """The mission's inclusion polygon as fence items. A local mission's corners are placed from
    ``ekf_origin`` with the flavour's projection."""
    ring = grid.fence_polygon(mission, ekf_origin, projection=flavour)
    return [Vertex(INCLUSION, float(len(ring)), round(lat * 1e7), round(lon * 1e7)) for lat, lon in ring]


# ---------------------------------------------------------------- the exchange


class LinkExchange:
    """Request and answer over a Link (``poll()``, ``send()``, optionally ``fileno()``): answers come
    from ``target_system``; every other message goes to ``on_message``. Timeouts in wall seconds."""

    def __init__(self, link, target_system: int, target_component: int = mavlink.MAV_COMP_ID_AUTOPILOT1,
                 on_message: Callable[[object], None] | None = None, wall: Callable[[], float] = time.monotonic):
        self.link, self.target = link, (target_system, target_component)
        self.on_message = on_message
        self.wall = wall

    def send(self, msg) -> None:
        self.link.send(msg)

    def receive(self, types: set[str], timeout_s: float, pred: Callable[[object], bool] | None = None):
        deadline = self.wall() + timeout_s
        fileno = getattr(self.link, "fileno", None)
        while True:
            for msg in self.link.poll():
                if msg.get_srcSystem() == self.target[0] and msg.get_type() in types and (pred is None or pred(msg)):
                    return msg
                if self.on_message:
                    self.on_message(msg)
            left = deadline - self.wall()
            if left <= 0:
                return None
            wait_readable([fileno() if callable(fileno) else None], min(left, 0.02))


class _Failed(Exception):
    pass


@dataclass
class _Talk:
    ex: object
    target: tuple[int, int]
    timeout_s: float
    retries: int

    def ask(self, msg, types: set[str], what: str, pred=None):
        """Send ``msg`` and wait for an answer, resending on silence; raises _Failed."""
        for _ in range(self.retries + 1):
            self.ex.send(msg)
            answer = self.ex.receive(types, self.timeout_s, pred)
            if answer is not None:
                return answer
        raise _Failed(f"no answer to {what} after {self.retries + 1} tries of {self.timeout_s:g} s")

    def _item_message(self, seq: int, v: Vertex):
        return mavlink.MAVLink_mission_item_int_message(*self.target, seq, v.frame, v.command, 0, 1, v.param1, 0, 0, 0,
                                                        v.lat_e7, v.lon_e7, v.alt, FENCE)

    def upload(self, items: list[Vertex]) -> None:
        types = {"MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"}
        fence_only = lambda m: getattr(m, "mission_type", 0) == FENCE  # noqa: E731 - a one-line filter
        msg = mavlink.MAVLink_mission_count_message(*self.target, len(items), FENCE)
        for _ in range(4 * len(items) + 4):  # every item once, and a few repeats the vehicle asks for
            answer = self.ask(msg, types, "the fence upload", fence_only)
            if answer.get_type() == "MISSION_ACK":
                if answer.type != mavlink.MAV_MISSION_ACCEPTED:
                    raise _Failed(f"the autopilot refused the fence: "
                                  f"{mavlink.enums['MAV_MISSION_RESULT'][answer.type].name}")
                return
            if not 0 <= answer.seq < len(items):
                raise _Failed(f"the autopilot asked for fence item {answer.seq} of {len(items)}")
            msg = self._item_message(answer.seq, items[answer.seq])
        raise _Failed("the fence upload did not end (the autopilot kept asking)")

    def download(self) -> list[Vertex]:
        fence_only = lambda m: getattr(m, "mission_type", 0) == FENCE  # noqa: E731
        count = self.ask(mavlink.MAVLink_mission_request_list_message(*self.target, FENCE), {"MISSION_COUNT"},
                         "the fence read-back (MISSION_REQUEST_LIST)", fence_only).count
        out = []
        for seq in range(count):
            m = self.ask(mavlink.MAVLink_mission_request_int_message(*self.target, seq, FENCE), {"MISSION_ITEM_INT"},
                         f"fence item {seq}", lambda m, s=seq: fence_only(m) and m.seq == s)
            out.append(Vertex(m.command, m.param1, m.x, m.y, m.frame, m.z))
        self.ex.send(mavlink.MAVLink_mission_ack_message(*self.target, mavlink.MAV_MISSION_ACCEPTED, FENCE))
        return out

    def clear(self) -> None:
        ack = self.ask(mavlink.MAVLink_mission_clear_all_message(*self.target, FENCE), {"MISSION_ACK"},
                       "MISSION_CLEAR_ALL", lambda m: getattr(m, "mission_type", 0) == FENCE)
        if ack.type != mavlink.MAV_MISSION_ACCEPTED:
            raise _Failed(f"the autopilot refused to clear its fence: "
                          f"{mavlink.enums['MAV_MISSION_RESULT'][ack.type].name}")

    def read_param(self, flavour: str, name: str) -> tuple[float, int]:
        m = self.ask(mavlink.MAVLink_param_request_read_message(*self.target, name.encode(), -1), {"PARAM_VALUE"},
                     f"PARAM_REQUEST_READ {name}", lambda m: text_field(m.param_id, 16) == name)
        return autopilot_params.decode(flavour, m.param_value, m.param_type), m.param_type

    def write_param(self, flavour: str, name: str, value: float, ptype: int) -> float:
        m = self.ask(mavlink.MAVLink_param_set_message(*self.target, name.encode(),
                                                       autopilot_params.encode(flavour, value, ptype), ptype),
                     {"PARAM_VALUE"}, f"PARAM_SET {name}", lambda m: text_field(m.param_id, 16) == name)
        return autopilot_params.decode(flavour, m.param_value, m.param_type)


def talk_for(ex, mission) -> _Talk:
    f = mission.failsafe
    return _Talk(ex, ex.target, f.command_timeout_s, f.command_retries)


def inside_fence(items: list[Vertex], lat: float, lon: float) -> bool:
    """Whether (lat, lon) is inside the inclusion polygon ``items`` (even-odd rule, in a plane about
    its first vertex)."""
    ref = items[0].lat_e7 / 1e7, items[0].lon_e7 / 1e7
    ring = [grid.project_ne(*ref, v.lat_e7 / 1e7, v.lon_e7 / 1e7) for v in items]
    x, y = grid.project_ne(*ref, lat, lon)
    inside = False
    for (x1, y1), (x2, y2) in zip(ring, ring[1:] + ring[:1], strict=True):
        if (x1 > x) != (x2 > x) and y < y1 + (x - x1) * (y2 - y1) / (x2 - x1):
            inside = not inside
    return inside


def _compare(sent: list[Vertex], got: list[Vertex]) -> str | None:
    if len(got) != len(sent):
        return f"the autopilot holds {len(got)} fence items, {len(sent)} were uploaded"
    for i, (a, b) in enumerate(zip(sent, got, strict=True)):
        if a.key() != b.key():
            return f"fence item {i} reads back as {b.key()}, uploaded as {a.key()}"
    return None


def install(ex, mission, flavour: str, ekf_origin: grid.GlobalOrigin | None = None,
            vehicle_latlon: tuple[float, float] | None = None) -> FenceResult:
    """Upload, verify and enable the mission's fence; ``ok`` False with the reason on any failure.
    With ``vehicle_latlon`` (where it stands), a vehicle outside the fence fails before any upload:
    ArduPilot would refuse to arm, PX4 would act on the breach at take-off."""
    if mission.fence is None:
        return FenceResult(True, "the mission has no fence section: no autopilot fence")
    if mission.deployment.origin is None and ekf_origin is None:
        return FenceResult(False, "a local mission's fence needs the EKF origin (GPS_GLOBAL_ORIGIN)")
    talk = talk_for(ex, mission)
    wanted = fence_params(mission, flavour)
    items = polygon_items(mission, flavour, ekf_origin)
    if vehicle_latlon is not None and not inside_fence(items, *vehicle_latlon):
        return FenceResult(False, f"the vehicle at {vehicle_latlon[0]:.7f}, {vehicle_latlon[1]:.7f} is outside the "
                                  "fence (the grid + geofence_margin_m): take off inside it")
    saved = Saved()
    try:
        saved.items = talk.download()
        saved.params = {n: talk.read_param(flavour, n) for n in wanted}
        talk.upload(items)
        problem = _compare(items, talk.download())
        if problem:
            return FenceResult(False, problem, saved)
        for name, value in wanted.items():
            got = talk.write_param(flavour, name, value, saved.params[name][1])
            if abs(got - value) > 1e-3 * max(1.0, abs(value)):
                return FenceResult(False, f"{name} reads back {got:g} after setting {value:g}", saved)
    except _Failed as e:
        return FenceResult(False, str(e), saved)
    summary = ", ".join(f"{n} {v:g}" for n, v in wanted.items())
    return FenceResult(True, f"fence of {len(items)} vertices uploaded and read back; {summary}", saved)


def after_flight(ex, mission, flavour: str, saved: Saved | None) -> FenceResult:
    """The mission's ``fence.after_flight``: restore, remove or keep."""
    if mission.fence is None or mission.fence.after_flight == "keep":
        return FenceResult(True, "fence kept")
    if saved is None:
        return FenceResult(False, "nothing saved before the flight to restore")
    talk = talk_for(ex, mission)
    try:
        for name, (value, ptype) in saved.params.items():
            talk.write_param(flavour, name, value, ptype)
        if mission.fence.after_flight == "restore" and saved.items:
            talk.upload(saved.items)
            problem = _compare(saved.items, talk.download())
            if problem:
                return FenceResult(False, problem)
            return FenceResult(True, f"the autopilot's own fence ({len(saved.items)} items) and parameters restored")
        talk.clear()
    except _Failed as e:
        return FenceResult(False, str(e))
    return FenceResult(True, "fence polygon removed, parameters as before the flight")
