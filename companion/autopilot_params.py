"""Reading and writing the autopilot's parameters from the companion's loop (PARAM_REQUEST_READ /
PARAM_SET, answered by PARAM_VALUE), and what their values mean.

PX4 sends integer parameters bytewise (the integer's bits in the float field,
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); ArduPilot casts them to float. ``decode`` undoes
either. Every wait runs the companion's own loop (``comp.wait_for``), so the HEARTBEAT and the
setpoint stream go on meanwhile.
"""

from __future__ import annotations

import struct

from companion import autopilot as ap
from companion.mavlink import mavlink

_INT_FORMATS = {
    mavlink.MAV_PARAM_TYPE_UINT8: "<B", mavlink.MAV_PARAM_TYPE_INT8: "<b",
    mavlink.MAV_PARAM_TYPE_UINT16: "<H", mavlink.MAV_PARAM_TYPE_INT16: "<h",
    mavlink.MAV_PARAM_TYPE_UINT32: "<I", mavlink.MAV_PARAM_TYPE_INT32: "<i",
}


def decode(flavour: str, value: float, ptype: int | None) -> float:
    """A PARAM_VALUE's value as a number, whichever way the autopilot encoded it."""
    fmt = _INT_FORMATS.get(ptype) if ptype is not None else None
    if flavour != ap.PX4 or fmt is None:
        return float(value)
    raw = struct.pack("<f", value)
    size = struct.calcsize(fmt)
    return float(struct.unpack(fmt, raw[:size])[0])


def encode(flavour: str, value: float, ptype: int) -> float:
    """The float to put in PARAM_SET's param_value for ``value`` of type ``ptype``."""
    fmt = _INT_FORMATS.get(ptype)
    if flavour != ap.PX4 or fmt is None:
        return float(value)
    raw = struct.pack(fmt, round(value)).ljust(4, b"\0")
    return struct.unpack("<f", raw)[0]


def read(comp, names, timeout_s: float | None = None) -> dict[str, float | None]:
    """The named parameters' values (None: no PARAM_VALUE, i.e. not on this autopilot), asked
    ``command_retries + 1`` times at most, each round waiting ``command_timeout_s`` (a round trip,
    timed like a command's ACK)."""
    f = comp.m.failsafe
    names = list(dict.fromkeys(names))
    v = comp.v
    for name in names:
        v.params.pop(name, None)
    wait_s = f.command_timeout_s if timeout_s is None else timeout_s
    for _ in range(f.command_retries + 1):
        missing = [n for n in names if n not in v.params]
        if not missing:
            break
        for n in missing:
            comp._send_ap(mavlink.MAVLink_param_request_read_message(v.sysid, v.compid, n.encode(), -1))
        try:
            comp.wait_for(lambda: all(n in v.params for n in names), f"PARAM_VALUE {missing}", reply_s=wait_s)
        except ap.FlightError:
            continue
    return {n: (decode(v.flavour, v.params[n], v.param_types.get(n)) if n in v.params else None) for n in names}


def write(comp, name: str, value: float, ptype: int = mavlink.MAV_PARAM_TYPE_REAL32) -> float | None:
    """PARAM_SET, resent until a PARAM_VALUE answers; the value the autopilot reports back (None:
    no answer)."""
    f = comp.m.failsafe
    v = comp.v
    for _ in range(f.command_retries + 1):
        v.params.pop(name, None)
        comp._send_ap(mavlink.MAVLink_param_set_message(v.sysid, v.compid, name.encode(),
                                                        encode(v.flavour, value, ptype), ptype))
        try:
            comp.wait_for(lambda: name in v.params, f"PARAM_VALUE {name}", reply_s=f.command_timeout_s)
        except ap.FlightError:
            continue
        return decode(v.flavour, v.params[name], v.param_types.get(name))
    return None
