"""The mission's speed and acceleration limits, set on the autopilot and read back.

The missions assume a charger that flies ``deployment.max_speed_m_s`` and accelerates at
``deployment.max_accel_m_s2`` (the shipped ones: 12 m/s, 8 m/s²); an autopilot left at its own
defaults flies slower (ArduCopter's WPNAV_SPEED 10 m/s, WPNAV_ACCEL 2.5 m/s² took ~4.5 s per 10 m
hop) and the harvest suffers in transit. Before arming, the companion writes them (PX4
``MPC_XY_VEL_MAX``, ``MPC_ACC_HOR_MAX`` in m/s and m/s²; ArduPilot ``WPNAV_SPEED``, ``WPNAV_ACCEL``
in cm/s and cm/s²), reads them back, and refuses to fly, naming the values it found, if the
autopilot did not take them.

PX4's MPC_XY_CRUISE (5 m/s by default) is left alone on purpose: it limits the trajectories PX4
plans itself (auto modes, its goto interface), not OFFBOARD position setpoints, which go to the position
controller capped by MPC_XY_VEL_MAX alone (mc_pos_control's setVelocityLimits). Measured on PX4 SIH
v1.16: a 40 m OFFBOARD hop peaked at 9.4 m/s with MPC_XY_CRUISE 5 and 9.5 m/s with 2
(docs/end-to-end.md).
"""

from __future__ import annotations

from companion import autopilot as ap

# flavour -> ((parameter, mission field, autopilot units per SI unit), ...)

LIMIT_PARAMS = {
    ap.PX4: (("MPC_XY_VEL_MAX", "max_speed_m_s", 1.0), ("MPC_ACC_HOR_MAX", "max_accel_m_s2", 1.0)),
    ap.ARDUPILOT: (("WPNAV_SPEED", "max_speed_m_s", 100.0), ("WPNAV_ACCEL", "max_accel_m_s2", 100.0)),
}
REL_TOL = 0.01


def wanted(flavour: str, deployment) -> dict[str, float]:
    """Parameter -> value in the autopilot's units, from the mission."""
    return {name: getattr(deployment, field) * scale for name, field, scale in LIMIT_PARAMS[flavour]}


def mismatches(want: dict[str, float], found: dict[str, float | None]) -> dict[str, float | None]:
    """The parameters whose value read back is missing or not the one wanted."""
    return {n: found.get(n) for n, w in want.items()
            if found.get(n) is None or abs(found[n] - w) > REL_TOL * max(abs(w), 1e-9)}


def apply(pilot) -> dict[str, float]:
    """Write the mission's limits through ``pilot`` (companion.pilot), read them back; the values
    read. Raises FlightError (nothing armed yet) when the autopilot did not take them."""
    want = wanted(pilot.v.flavour, pilot.m.deployment)
    for name, value in want.items():
        pilot.write_param(name, value)
    found = pilot.read_params(list(want))
    bad = mismatches(want, found)
    if bad:
        what = ", ".join(f"{n} = {'no answer' if v is None else f'{v:g}'} (mission: {want[n]:g})"
                         for n, v in bad.items())
        raise ap.FlightError(f"the autopilot did not take the mission's speed/acceleration limits: {what}; "
                             "not flying (set them on the autopilot or change deployment.max_speed_m_s / "
                             "max_accel_m_s2)")
    pilot.event("limits_set", **{n: round(v, 3) for n, v in found.items()})
    return found
