"""pymavlink set up once for the whole project: MAVLink 2, ardupilotmega dialect (a superset of common).

pymavlink chooses MAVLink 1 or 2 from the MAVLINK20 environment variable when it is first
imported, so every module gets ``mavutil`` from here, never directly.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("MAVLINK_DIALECT", "ardupilotmega")

from pymavlink import mavutil

mavutil.set_dialect("ardupilotmega")
mavlink = mavutil.mavlink



def enum_name(enum: str, value: int, short: bool = False) -> str:
    """The name of ``value`` in MAVLink enum ``enum`` (``short``: without the enum's prefix, e.g.
    ``ACCEPTED`` for MAV_RESULT_ACCEPTED); ``"<enum> <value>"`` for a value the dialect lacks."""
    e = mavlink.enums[enum].get(value)
    if e is None or e.name.endswith("ENUM_END"):
        return f"{enum} {value}"
    return e.name.removeprefix(enum + "_") if short else e.name


def command_name(cmd: int) -> str:
    return enum_name("MAV_CMD", cmd)


def result_name(result: int, short: bool = False) -> str:
    return enum_name("MAV_RESULT", result, short)


def text_field(raw, limit: int | None = None) -> str:
    """A MAVLink char[] field (a NAMED_VALUE name, a param_id) as text, NUL padding dropped."""
    if isinstance(raw, (bytes, bytearray)):
        raw = bytes(raw).decode("ascii", errors="replace")
    text = str(raw).rstrip("\x00")
    return text if limit is None else text[:limit]


__all__ = ["command_name", "enum_name", "mavlink", "mavutil", "result_name", "text_field"]
