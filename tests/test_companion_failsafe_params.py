"""companion/failsafe_params.py: the pre-flight report of every autopilot failsafe setting that
makes the reaction to a lost companion differ from the mission's failsafe section."""

from __future__ import annotations

from companion.core.mission import load_mission
from companion.failsafe_params import assess

FS = load_mission("mission_configs/scenario-1.yaml").failsafe  # resume_after_link_loss: true

PX4_SIH = {"COM_OF_LOSS_T": 5.0, "COM_OBL_RC_ACT": 0, "COM_RC_IN_MODE": 1, "NAV_DLL_ACT": 0, "COM_DL_LOSS_T": 50,
           "NAV_RCL_ACT": 2, "COM_OBC_LOSS_T": 25.0}
COPTER_SITL = {"FS_GCS_ENABLE": 0, "FS_GCS_TIMEOUT": 5.0, "FS_OPTIONS": 16, "GUID_TIMEOUT": 3.0}


def differing(findings):
    return {f.param: f for f in findings if f.differs}


def test_px4_sih_defaults_position_fallback_without_rc_differs():
    d = differing(assess("px4", FS, PX4_SIH))
    assert set(d) == {"COM_OBL_RC_ACT"}
    assert "descends, lands and disarms" in d["COM_OBL_RC_ACT"].reaction
    assert d["COM_OBL_RC_ACT"].fix == "set COM_OBL_RC_ACT 5 (Hold)"


def test_px4_hold_fallback_is_what_the_mission_assumes():
    assert differing(assess("px4", FS, {**PX4_SIH, "COM_OBL_RC_ACT": 5})) == {}


def test_px4_every_differing_setting_is_reported():
    d = differing(assess("px4", FS, {**PX4_SIH, "COM_OBL_RC_ACT": 4, "NAV_DLL_ACT": 2}))
    assert set(d) == {"COM_OBL_RC_ACT", "NAV_DLL_ACT"}
    assert "Land" in d["COM_OBL_RC_ACT"].reaction and "Return" in d["NAV_DLL_ACT"].reaction
    # every setting is listed, differing or not
    assert {f.param for f in assess("px4", FS, PX4_SIH)} >= {"COM_OF_LOSS_T", "COM_OBL_RC_ACT", "NAV_DLL_ACT"}


def test_px4_without_resume_a_landing_fallback_is_consistent():
    no_resume = FS.__class__(**{**{k: getattr(FS, k) for k in FS.__dataclass_fields__},
                                "resume_after_link_loss": False})
    assert "COM_OBL_RC_ACT" not in differing(assess("px4", no_resume, {**PX4_SIH, "COM_OBL_RC_ACT": 4}))


def test_ardupilot_gcs_failsafe_differs_unless_it_keeps_guided():
    assert differing(assess("ardupilot", FS, COPTER_SITL)) == {}
    d = differing(assess("ardupilot", FS, {**COPTER_SITL, "FS_GCS_ENABLE": 1}))
    assert set(d) == {"FS_GCS_ENABLE"} and "RTL" in d["FS_GCS_ENABLE"].reaction
    assert differing(assess("ardupilot", FS, {**COPTER_SITL, "FS_GCS_ENABLE": 1, "FS_OPTIONS": 16 | 4})) == {}


def test_missing_parameter_is_reported():
    d = differing(assess("px4", FS, {}))
    assert "COM_OBL_RC_ACT" in d and "COM_OF_LOSS_T" in d
