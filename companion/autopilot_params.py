"""What an autopilot's parameter values mean on the wire (PARAM_VALUE, PARAM_SET).

PX4 sends integer parameters bytewise (the integer's bits in the float field,
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); ArduPilot casts them to float. ``decode`` undoes
either, ``encode`` does it. The pilot (companion.pilot: ``read_params``, ``write_param``) reads and
writes them from the companion's loop.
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
