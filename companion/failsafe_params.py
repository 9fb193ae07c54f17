"""Pre-flight: the autopilot's own failsafe settings against the mission's ``failsafe:`` section.

What the companion assumes when it is lost (its link drops, or its process dies) is in the
mission: the vehicle keeps holding position where it was, so that the companion, back within
the link's timeouts, can take it up again (``resume_after_link_loss``). That holds on PX4 when the
offboard-loss fallback is a mode that holds without a pilot, and on ArduCopter when GUIDED simply
keeps its last target (no GCS failsafe). Before arming, the companion reads every setting below and
reports each one that makes the vehicle's reaction to a lost companion differ, with what to set.
It reports; it does not refuse (the site may want an RTL): the flight log and the console say it.

Observed on PX4 SIH (v1.16, COM_OBL_RC_ACT 0, no RC): after COM_OF_LOSS_T the vehicle switched to
Position mode, which cannot run without manual control, descended, landed and disarmed within
~13 s; re-arming was then refused for a while. ArduCopter SITL with FS_GCS_ENABLE 0 stayed armed in
GUIDED, holding the last position, 25 s and more.
"""

from __future__ import annotations

from dataclasses import dataclass

from companion import autopilot as ap

PX4_OBL_ACTIONS = {0: "Position mode", 1: "Altitude mode", 2: "Manual mode", 3: "Return (RTL)", 4: "Land",
                   5: "Hold", 6: "Terminate", 7: "Disarm"}
PX4_DLL_ACTIONS = {0: "disabled", 1: "Hold", 2: "Return (RTL)", 3: "Land", 5: "Terminate", 6: "Disarm"}
PX4_RC_IN_MODES = {0: "RC only", 1: "joystick (MAVLink) only", 2: "RC and joystick, fallback",
                   3: "RC or joystick, first kept", 4: "stick input disabled"}
COPTER_FS_GCS = {0: "disabled", 1: "RTL", 2: "continue AUTO mission, else RTL", 3: "SmartRTL or RTL",
                 4: "SmartRTL or Land", 5: "Land", 6: "DO_LAND_START or RTL"}
COPTER_FS_OPTION_CONTINUE_GUIDED = 4  # FS_OPTIONS bit 2: continue in GUIDED on a GCS failsafe

PARAMS = {
    ap.PX4: ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_RC_IN_MODE", "NAV_DLL_ACT", "COM_DL_LOSS_T", "NAV_RCL_ACT",
             "COM_OBC_LOSS_T"),
    ap.ARDUPILOT: ("FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "FS_OPTIONS", "GUID_TIMEOUT"),
}


@dataclass(frozen=True)
class Finding:
    param: str
    value: float | None
    reaction: str  # what the autopilot does with this value when the companion is lost
    differs: bool  # from what the mission's failsafe section assumes
    fix: str = ""  # what to set, where it differs

    def as_dict(self) -> dict:
        d = {"param": self.param, "value": self.value, "reaction": self.reaction, "differs": self.differs}
        if self.fix:
            d["fix"] = self.fix
        return d


def _name(table: dict, value: float | None) -> str:
    return "not on this autopilot" if value is None else table.get(int(value), f"value {value:g}")


def assess(flavour: str, failsafe, p: dict[str, float | None]) -> list[Finding]:
    """Every setting's reaction, and whether it differs from the mission's assumption."""
    resume = failsafe.resume_after_link_loss
    out: list[Finding] = []
    if flavour == ap.PX4:
        of = p.get("COM_OF_LOSS_T")
        out.append(Finding("COM_OF_LOSS_T", of, "no value read" if of is None else
                           f"the offboard-loss failsafe starts {of:g} s after our last setpoint", of is None,
                           "" if of is not None else "check the parameter"))
        obl, rc_in = p.get("COM_OBL_RC_ACT"), p.get("COM_RC_IN_MODE")
        act = _name(PX4_OBL_ACTIONS, obl)
        if obl is None:
            out.append(Finding("COM_OBL_RC_ACT", obl, act, True, "set COM_OBL_RC_ACT 5 (Hold)"))
        elif int(obl) == 5:
            out.append(Finding("COM_OBL_RC_ACT", obl, "falls back to Hold: holds position, we can resume", False))
        elif int(obl) in (0, 1, 2):
            out.append(Finding("COM_OBL_RC_ACT", obl,
                               f"falls back to {act}, which needs manual control (COM_RC_IN_MODE "
                               f"{_name(PX4_RC_IN_MODES, rc_in)}); with no RC/joystick PX4 descends, lands and "
                               "disarms instead", resume, "set COM_OBL_RC_ACT 5 (Hold)" if resume else ""))
        else:
            out.append(Finding("COM_OBL_RC_ACT", obl, f"falls back to {act}: the vehicle does not wait for us",
                               resume, "set COM_OBL_RC_ACT 5 (Hold)" if resume else ""))
        dll = p.get("NAV_DLL_ACT")
        if dll is not None and int(dll) != 0:
            out.append(Finding("NAV_DLL_ACT", dll, f"a lost ground station (COM_DL_LOSS_T {p.get('COM_DL_LOSS_T')} s) "
                               f"triggers {_name(PX4_DLL_ACTIONS, dll)} while we fly (our HEARTBEAT is not a GCS's)",
                               True, "set NAV_DLL_ACT 0 or keep a ground station linked"))
        else:
            out.append(Finding("NAV_DLL_ACT", dll, "no data-link-loss action", False))
        for name, what in (("NAV_RCL_ACT", "RC loss action (only once an RC was seen)"),
                           ("COM_OBC_LOSS_T", "onboard-computer loss: a warning only"),
                           ("COM_RC_IN_MODE", _name(PX4_RC_IN_MODES, p.get("COM_RC_IN_MODE")))):
            out.append(Finding(name, p.get(name), what, False))
    else:
        gcs, opts = p.get("FS_GCS_ENABLE"), p.get("FS_OPTIONS")
        keeps_guided = opts is not None and int(opts) & COPTER_FS_OPTION_CONTINUE_GUIDED
        if gcs is None or int(gcs) == 0:
            out.append(Finding("FS_GCS_ENABLE", gcs, "no GCS failsafe: GUIDED holds the last target", gcs is None,
                               "" if gcs is not None else "check the parameter"))
        elif keeps_guided:
            out.append(Finding("FS_GCS_ENABLE", gcs, "GCS failsafe on, but FS_OPTIONS keeps GUIDED going", False))
        else:
            out.append(Finding("FS_GCS_ENABLE", gcs,
                               f"a lost GCS (FS_GCS_TIMEOUT {p.get('FS_GCS_TIMEOUT')} s) triggers "
                               f"{_name(COPTER_FS_GCS, gcs)}: the vehicle does not wait for us", True,
                               "set FS_GCS_ENABLE 0, or FS_OPTIONS bit 2 (continue in GUIDED)"))
        out.append(Finding("FS_OPTIONS", opts, "failsafe options bitmask", False))
        out.append(Finding("GUID_TIMEOUT", p.get("GUID_TIMEOUT"),
                           "applies to velocity/acceleration targets only; position targets are held", False))
    return out


def check(pilot) -> list[Finding]:
    """Read the settings through ``pilot`` (companion.pilot), log them all (event
    ``failsafe_params``), say each that differs."""
    fl = pilot.v.flavour
    values = pilot.read_params(PARAMS[fl])
    findings = assess(fl, pilot.m.failsafe, values)
    differ = [f for f in findings if f.differs]
    pilot.event("failsafe_params", differs=[f.param for f in differ], settings=[f.as_dict() for f in findings])
    for f in differ:
        pilot.event("failsafe_param_differs", param=f.param, value=f.value, reaction=f.reaction, fix=f.fix)
    return findings
