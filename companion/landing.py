"""How long a landing may take, in vehicle time: from the altitude and the autopilot's own
descent speed, so that neither a slow real descent (PX4 0.7 m/s, ArduCopter 0.5 m/s near the
ground) nor a speed-up makes the companion give up early.
"""

from __future__ import annotations

from companion import (
    autopilot as ap,  # The descent-speed parameter, and its stock value should the autopilot not answer.
)

# name, default, factor to m/s
DESCENT_PARAM = {ap.PX4: ("MPC_LAND_SPEED", 0.7, 1.0), ap.ARDUPILOT: ("LAND_SPEED", 50.0, 0.01)}
# (D) The descent at the slowest speed times 1.5 (the final approach slows), plus touchdown
# detection and the auto-disarm (PX4 COM_DISARM_LAND 2 s, ArduCopter ~1 s): 20 s.
DESCENT_FACTOR = 1.5
TOUCHDOWN_MARGIN_S = 20.0


def descent_speed_m_s(flavour: str, params: dict[str, float | None]) -> float:
    name, default, scale = DESCENT_PARAM[flavour]
    value = params.get(name)
    speed = (default if value is None else value) * scale
    return speed if speed > 0.05 else default * scale


def land_limit_vehicle_s(altitude_m: float, descent_m_s: float) -> float:
    """Vehicle seconds to allow from the LAND command to the vehicle on the ground (or disarmed)."""
    return DESCENT_FACTOR * max(0.0, altitude_m) / descent_m_s + TOUCHDOWN_MARGIN_S
