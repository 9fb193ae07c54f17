"""The PARAM protocol's table: names, values, MAVLink types, and how values travel in the float
``param_value`` field (PX4 copies integer bits bytewise, ArduPilot casts to float)."""

from __future__ import annotations

import math
import struct

from companion.mavlink import mavlink

INT_TYPES = {
    mavlink.MAV_PARAM_TYPE_UINT8: "<B", mavlink.MAV_PARAM_TYPE_INT8: "<b",
    mavlink.MAV_PARAM_TYPE_UINT16: "<H", mavlink.MAV_PARAM_TYPE_INT16: "<h",
    mavlink.MAV_PARAM_TYPE_UINT32: "<I", mavlink.MAV_PARAM_TYPE_INT32: "<i",
}


class ParamTable:
    def __init__(self, defaults: dict[str, tuple[float, int]], bytewise: bool):
        self._names = list(defaults)
        self._values = {k: float(v) for k, (v, _) in defaults.items()}
        self._types = {k: t for k, (_, t) in defaults.items()}
        self.bytewise = bytewise

    def __len__(self) -> int:
        return len(self._names)

    def __contains__(self, name: str) -> bool:
        return name in self._values

    def names(self) -> list[str]:
        return list(self._names)

    def get(self, name: str) -> float:
        return self._values[name]

    def set(self, name: str, value: float) -> None:
        self._values[name] = float(value)

    def index(self, name: str) -> int:
        return self._names.index(name)

    def name_at(self, index: int) -> str | None:
        return self._names[index] if 0 <= index < len(self._names) else None

    def type_of(self, name: str) -> int:
        return self._types[name]

    def encode(self, name: str) -> float:
        """The float that carries ``name``'s value in PARAM_VALUE."""
        v, t = self._values[name], self._types[name]
        if t in INT_TYPES and self.bytewise:
            fmt = INT_TYPES[t]
            raw = struct.pack(fmt, int(v)).ljust(4, b"\0")
            return struct.unpack("<f", raw)[0]
        return v

    def decode(self, name: str, wire_value: float, wire_type: int) -> float | None:
        """The value a PARAM_SET carries, or None if it is not a number of the parameter's kind."""
        t = self._types[name]
        if t in INT_TYPES:
            if self.bytewise:
                raw = struct.pack("<f", wire_value)
                fmt = INT_TYPES[t]
                return float(struct.unpack(fmt, raw[:struct.calcsize(fmt)])[0])
            if not math.isfinite(wire_value):
                return None
            return float(round(wire_value))
        if not math.isfinite(wire_value):
            return None
        return float(wire_value)

    def value_message(self, name: str) -> mavlink.MAVLink_param_value_message:
        return mavlink.MAVLink_param_value_message(
            name.encode("ascii"), self.encode(name), self._types[name], len(self._names), self.index(name))
