"""The fault-injection spec, in the manner of QGroundControl's MockLink, parsed in one place.

``tuav mock-vehicle --faults SPEC`` and ``tuav demo --faults SPEC`` take the same SPEC::

    loss=0.1,latency_ms=50,dup=0.01,reorder=0.01,garbage=0.01,blackout=600:3,override=1200,nak=arm

Items (comma-separated, ``key=value``; ``blackout``, ``override``, ``nak`` and ``refuse_mode``
may be repeated, or take several values joined with ``+``):

- ``loss=P``       drop each MAVLink frame with probability P, in both directions
- ``latency_ms=D`` deliver every frame D ms of vehicle time late, both directions
- ``dup=P``        send/handle a frame twice with probability P
- ``reorder=P``    hold a frame back (by ``REORDER_HOLD_S``) with probability P, so later ones overtake it
- ``garbage=P``    put 1..32 random bytes before an outgoing frame with probability P
- ``blackout=T:D`` drop all traffic both ways from vehicle time T s for D s
- ``override=T``   the "pilot" switches mode at vehicle time T s (PX4 -> POSCTL, ArduPilot -> LOITER)
- ``nak=C``        command C never gets a COMMAND_ACK (and does nothing): ``arm``, ``takeoff``,
                   ``land``, ``mode``, ``rtl``, a MAV_CMD name (``MAV_CMD_NAV_TAKEOFF`` or
                   ``nav_takeoff``) or number
- ``refuse_mode=M`` every request for mode M is refused (COMMAND_ACK DENIED), e.g. ``offboard``, ``guided``
- ``refuse_fence=1`` every fence upload is refused (MISSION_ACK MAV_MISSION_DENIED)

An empty SPEC (or ``none``) means no faults. Times are vehicle seconds.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from companion.core.errors import UserError
from companion.mavlink import command_name, mavlink

REORDER_HOLD_S = 0.05  # vehicle seconds a reordered frame is held back
MAX_GARBAGE_BYTES = 32

COMMAND_ALIASES = {
    "arm": mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
    "disarm": mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
    "takeoff": mavlink.MAV_CMD_NAV_TAKEOFF,
    "land": mavlink.MAV_CMD_NAV_LAND,
    "rtl": mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    "mode": mavlink.MAV_CMD_DO_SET_MODE,
    "set_mode": mavlink.MAV_CMD_DO_SET_MODE,
    "message_interval": mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
    "request_message": mavlink.MAV_CMD_REQUEST_MESSAGE,
}

_PROBABILITIES = ("loss", "dup", "reorder", "garbage")
_REPEATABLE = ("blackout", "override", "nak", "refuse_mode")
KEYS = (*_PROBABILITIES, "latency_ms", "refuse_fence", *_REPEATABLE)


@dataclass(frozen=True)
class FaultSpec:
    loss: float = 0.0
    latency_ms: float = 0.0
    dup: float = 0.0
    reorder: float = 0.0
    garbage: float = 0.0
    blackouts: tuple[tuple[float, float], ...] = ()   # (start_s, duration_s)
    overrides: tuple[float, ...] = ()                  # vehicle times of pilot overrides
    nak_commands: tuple[int, ...] = ()                 # MAV_CMD ids
    refuse_modes: tuple[str, ...] = ()                 # upper-case mode names
    refuse_fence: bool = False                         # every fence upload refused

    @property
    def any(self) -> bool:
        return self != FaultSpec()

    @property
    def link_faults(self) -> bool:
        return bool(self.loss or self.latency_ms or self.dup or self.reorder or self.garbage or self.blackouts)

    def in_blackout(self, t_s: float) -> bool:
        return any(start <= t_s < start + dur for start, dur in self.blackouts)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["nak_commands"] = [command_name(c) for c in self.nak_commands]
        return d


def _bad(item: str, expected: str) -> UserError:
    return UserError(f"--faults: item {item!r}: expected {expected}")


def _number(item: str, text: str, what: str, lo: float = 0.0, hi: float = math.inf) -> float:
    try:
        v = float(text)
    except ValueError:
        raise _bad(item, what) from None
    if not math.isfinite(v) or not lo <= v <= hi:
        raise _bad(item, what)
    return v


def _command(item: str, text: str) -> int:
    t = text.strip().lower()
    if t in COMMAND_ALIASES:
        return COMMAND_ALIASES[t]
    if t.isdigit():
        return int(t)
    name = t.upper() if t.upper().startswith("MAV_CMD_") else "MAV_CMD_" + t.upper()
    value = getattr(mavlink, name, None)
    if isinstance(value, int):
        return value
    raise _bad(item, "a command: arm, takeoff, land, mode, rtl, a MAV_CMD name or a number")


def parse_faults(spec: str | None) -> FaultSpec:
    """Parse a --faults SPEC; a UserError names the offending item."""
    if spec is None or spec.strip().lower() in ("", "none"):
        return FaultSpec()
    values: dict = {k: 0.0 for k in _PROBABILITIES}
    values["latency_ms"] = 0.0
    blackouts: list[tuple[float, float]] = []
    overrides: list[float] = []
    naks: list[int] = []
    refuse: list[str] = []
    seen: set[str] = set()
    for raw in spec.split(","):
        item = raw.strip()
        if not item:
            continue
        key, sep, value = item.partition("=")
        key, value = key.strip().lower(), value.strip()
        if not sep or not value:
            raise _bad(item, "key=value, with key one of " + ", ".join(KEYS))
        if key not in KEYS:
            raise _bad(item, "a key among " + ", ".join(KEYS))
        if key in seen and key not in _REPEATABLE:
            raise _bad(item, f"{key} at most once")
        seen.add(key)
        if key in _PROBABILITIES:
            values[key] = _number(item, value, "a probability in [0, 1]", 0.0, 1.0)
        elif key == "latency_ms":
            values[key] = _number(item, value, "a latency in ms, >= 0 and <= 10000", 0.0, 10000.0)
        elif key == "refuse_fence":
            if value not in ("0", "1"):
                raise _bad(item, "refuse_fence=1 (or 0)")
            values[key] = value == "1"
        else:
            for part in value.split("+"):
                if key == "blackout":
                    start, colon, dur = part.partition(":")
                    if not colon:
                        raise _bad(item, "blackout=START_S:DURATION_S (vehicle seconds)")
                    blackouts.append((_number(item, start, "START_S >= 0", 0.0),
                                      _number(item, dur, "DURATION_S > 0", 1e-9)))
                elif key == "override":
                    overrides.append(_number(item, part, "override=T_S, a vehicle time >= 0", 0.0))
                elif key == "nak":
                    naks.append(_command(item, part))
                else:
                    if not part.replace("_", "").replace(".", "").isalnum():
                        raise _bad(item, "refuse_mode=MODE, e.g. offboard or guided")
                    refuse.append(part.upper())
    return FaultSpec(loss=values["loss"], latency_ms=values["latency_ms"], dup=values["dup"],
                     reorder=values["reorder"], garbage=values["garbage"], blackouts=tuple(blackouts),
                     overrides=tuple(sorted(overrides)), nak_commands=tuple(dict.fromkeys(naks)),
                     refuse_modes=tuple(dict.fromkeys(refuse)), refuse_fence=bool(values.get("refuse_fence", False)))
