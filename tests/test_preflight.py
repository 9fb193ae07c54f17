"""``tuav preflight``: the companion's checks before arming, without arming, against the mock vehicle
and the rUAV emulator (lockstep processes on loopback): it passes where the companion would fly, and
fails, naming the check and why, on a policy for another mission, a failsafe setting that
contradicts the mission, a fence the autopilot refuses, a missing EKF origin, an rUAV that never
reports."""

from __future__ import annotations

import subprocess

import pytest
import yaml

from sim.e2e.demo import tuav_argv
from tests.test_companion_mock import ROOT, Flight

pytestmark = pytest.mark.timeout(240)


def _tuav(*args) -> list[str]:
    return tuav_argv(*map(str, args))

FIELD = ROOT / "mission_configs" / "scenario-1-field.yaml"
SCENARIO_1 = ROOT / "mission_configs" / "scenario-1.yaml"
POLICY_1 = ROOT / "policies" / "scenario-1.npz"
POLICY_2 = ROOT / "policies" / "scenario-2.npz"


def _preflight(tmp_path, flavour="ardupilot", mission=SCENARIO_1, policy=POLICY_1, faults=None, emulator=True):
    """Preflight against the mock and the emulator, in lockstep; without the emulator (the rUAVs never
    report) free-running, since a lockstep mock waits for every peer before its first tick."""
    standin_mission = mission
    if mission == FIELD:  # the stand-ins take the grid in local NED, as tuav demo gives them
        from companion.core.mission import load_mission
        from sim.e2e.demo import mock_local_form

        standin_mission = tmp_path / "field-local.yaml"
        standin_mission.write_text(yaml.safe_dump(mock_local_form(load_mission(FIELD), flavour).to_dict()))
    f = Flight(tmp_path, flavour=flavour, faults=faults, mission=standin_mission, lockstep=emulator)
    f.companion_cmd = _tuav("preflight", "--policy", policy, "--mission", mission,
                            "--autopilot", f"udpin:127.0.0.1:{f.p_ap}", "--ruav-link", f"udpin:127.0.0.1:{f.p_ruav}",
                            *(["--lockstep"] if emulator else []), "--connect-timeout", 20,
                            "--ruav-wait", 20 if emulator else 3)
    if not emulator:  # the rUAVs never report
        f.emu_cmd = _tuav("ruavs", "--help")
    with f:
        try:
            out, err = f.comp.communicate(timeout=200)
        except subprocess.TimeoutExpired:
            f.comp.kill()
            out, err = f.comp.communicate()
            pytest.fail(f"preflight did not finish: {err[-2000:]}")
    lines = {line.split(":", 1)[0][6:]: line[:4].strip()  # "STATUS  name: why"
             for line in out.splitlines() if line[:4] in ("PASS", "WARN", "FAIL")}
    return f.comp.returncode, out, err, lines


def test_passes_on_the_mock_where_the_companion_would_fly(tmp_path):
    rc, out, err, lines = _preflight(tmp_path)
    assert rc == 0, out + err
    for name in ("mission checks", "policy against mission", "autopilot link", "rUAV telemetry", "readiness",
                 "origin", "speed and acceleration limits", "failsafe parameters", "fence"):
        assert lines.get(name) == "PASS", (name, out)
    assert lines.get("signing") == "WARN"  # no key given: said, not failed
    assert out.strip().splitlines()[-1] == "preflight: PASS"


def test_the_geographic_mission_passes_with_its_origin_and_fence(tmp_path):
    rc, out, err, lines = _preflight(tmp_path, mission=FIELD)
    assert rc == 0, out + err
    assert lines["origin"] == "PASS" and "EKF origin 47.39" in out
    assert lines["fence"] == "PASS" and "uploaded and read back" in out
    assert lines["fence after the flight"] == "PASS"


def test_fails_on_a_policy_for_another_mission(tmp_path):
    r = subprocess.run(_tuav("preflight", "--policy", POLICY_2, "--mission", SCENARIO_1,
                             "--autopilot", "udpin:127.0.0.1:9"), cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 1
    assert r.stdout.splitlines()[1].startswith("FAIL  policy against mission:"), r.stdout


def test_fails_on_a_failsafe_setting_that_contradicts_the_mission(tmp_path):
    # PX4's stock COM_OBL_RC_ACT 0 (Position, which needs a pilot) against resume_after_link_loss
    rc, out, _, lines = _preflight(tmp_path, flavour="px4")
    assert rc == 1 and lines["failsafe parameters"] == "FAIL" and "COM_OBL_RC_ACT" in out


def test_fails_on_a_fence_the_autopilot_refuses(tmp_path):
    rc, out, _, lines = _preflight(tmp_path, mission=FIELD, faults="refuse_fence=1")
    assert rc == 1 and lines["fence"] == "FAIL" and "DENIED" in out, out


def test_fails_on_a_missing_origin(tmp_path):
    rc, out, _, lines = _preflight(tmp_path, mission=FIELD, faults="nak=request_message")
    assert rc == 1 and lines["origin"] == "FAIL" and "no EKF origin" in out, out
    assert lines["fence"] == "FAIL"  # cannot be placed without it


def test_fails_on_an_ruav_that_never_reports(tmp_path):
    rc, out, _, lines = _preflight(tmp_path, emulator=False)
    assert rc == 1 and lines["rUAV telemetry"] == "FAIL" and "no BATTERY_STATUS" in out, out
