"""How an rUAV's battery travels in BATTERY_STATUS: the one encoder (rUAV emulator) and decoder
(companion).

The energy left is carried exactly enough to recover it to well within 0.1 Wh:
``energy_consumed`` (hJ, 1 hJ = 1/36 Wh = 0.028 Wh) holds capacity - B. ``battery_remaining`` (%)
is informative only. An rUAV below the reserve reports charge_state EMERGENCY: it has left.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.mavlink import mavlink

HJ_PER_WH = 36.0  # 1 Wh = 3600 J = 36 hJ
NOMINAL_CELL_MV = 3700
N_CELLS = 4


@dataclass(frozen=True)
class BatteryReport:
    battery_wh: float
    gone: bool  # the rUAV says it fell below the reserve and left the network


def battery_status_fields(battery_wh: float, capacity_wh: float, consumption_w: float, gone: bool) -> dict:
    """Keyword arguments for ``mavlink.MAVLink_battery_status_message`` for an rUAV's battery."""
    b = min(max(battery_wh, 0.0), capacity_wh)
    volts = NOMINAL_CELL_MV * N_CELLS / 1000.0
    state = (mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY if gone else mavlink.MAV_BATTERY_CHARGE_STATE_OK)
    return {
        "id": 0,
        "battery_function": mavlink.MAV_BATTERY_FUNCTION_ALL,
        "type": mavlink.MAV_BATTERY_TYPE_LIPO,
        "temperature": 32767,  # INT16_MAX: unknown
        "voltages": [NOMINAL_CELL_MV] * N_CELLS + [65535] * 6,
        "current_battery": -1 if gone else round(consumption_w / volts * 100),  # cA
        "current_consumed": round((capacity_wh - b) / volts * 1000),  # mAh
        "energy_consumed": round((capacity_wh - b) * HJ_PER_WH),  # hJ: the exact carrier
        "battery_remaining": round(100.0 * b / capacity_wh),
        "time_remaining": 0,
        "charge_state": state,
    }


def decode_battery_status(msg, capacity_wh: float) -> BatteryReport | None:
    """The battery an rUAV reports, or None for an impossible report (which the caller ignores)."""
    e = msg.energy_consumed
    if not isinstance(e, (int, float)) or (isinstance(e, float) and not math.isfinite(e)):
        return None
    if e < 0 or e > capacity_wh * HJ_PER_WH + 1:
        return None  # -1 is "unknown"; beyond the capacity is impossible
    if not (-1 <= msg.battery_remaining <= 100):
        return None
    gone = msg.charge_state in (mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY, mavlink.MAV_BATTERY_CHARGE_STATE_FAILED)
    return BatteryReport(battery_wh=capacity_wh - e / HJ_PER_WH, gone=gone)
