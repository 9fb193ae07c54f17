"""``tuav preflight`` on both SITLs, with the rUAV emulator reporting: every check passes where the
companion would fly (PX4 set up as the failsafe check asks, COM_OBL_RC_ACT 5: Hold), without
arming; on PX4's stock COM_OBL_RC_ACT 0 the failsafe check fails, naming it."""

from __future__ import annotations

import subprocess

import pytest

from sim.e2e.demo import tuav_argv
from sim.e2e.sitl_fault_runs import SitlFlight
from sim.standins.sitl import Sitl
from tests.sitl_support import require_sitl

RUAV_PORT = 14600  # the emulator's rUAV link inside the SITL's namespace (sim/e2e/sitl_fault_runs)


def _preflight(sitl: Sitl, tmp_path) -> tuple[int, str]:
    flight = SitlFlight(sitl, tmp_path, max_wall_s=120.0)
    try:
        r = subprocess.run(sitl.nsenter_argv(tuav_argv(
            "preflight", "--policy", str(flight.policy), "--mission", str(flight.mission_path),
            "--autopilot", sitl.companion_url, "--ruav-link", f"udpin:127.0.0.1:{RUAV_PORT}")),
            capture_output=True, text=True, timeout=120)
    finally:
        flight.stop()
    return r.returncode, r.stdout + r.stderr


@pytest.mark.sitl
@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_preflight_passes_on_the_sitl_without_arming(tmp_path, autopilot):
    require_sitl(autopilot)
    with Sitl(autopilot, speedup=4.0) as sitl:
        if autopilot == "px4":
            sitl.set_params({"COM_OBL_RC_ACT": 5})
        rc, out = _preflight(sitl, tmp_path)
        assert rc == 0, out
        assert out.strip().splitlines()[-1] == "preflight: PASS"
        for name in ("readiness", "speed and acceleration limits", "failsafe parameters", "rUAV telemetry"):
            assert f"PASS  {name}:" in out, (name, out)


@pytest.mark.sitl
def test_preflight_fails_on_px4s_stock_offboard_loss_action(tmp_path):
    require_sitl("px4")
    with Sitl("px4", speedup=4.0) as sitl:
        rc, out = _preflight(sitl, tmp_path)
    assert rc == 1 and "FAIL  failsafe parameters: COM_OBL_RC_ACT = 0" in out, out
