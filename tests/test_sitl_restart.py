"""Companion killed mid-mission and restarted, on the real autopilots (sim/standins/sitl.py):

* restarted within the autopilot's failsafe delay (ArduCopter: FS_GCS_ENABLE 0, GUIDED holds; PX4
  with COM_OBL_RC_ACT 5, what the companion's pre-flight check asks for: Hold holds), the episode
  resumes and the summary's totals match the emulator's within 1 %;
* restarted after PX4 gave up (COM_OBL_RC_ACT 0, no RC: it descended, landed, disarmed): a clear
  message, exit code 1, nothing re-armed.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from polling import wait_until

from companion.mavlink import mavlink
from sim.e2e.demo import read_jsonl
from sim.e2e.sitl_fault_runs import SitlFlight
from sim.standins.sitl import Sitl
from tests.sitl_support import require_sitl

BATTERIES = (22.5, 21.5, 23.5)
SPEEDUP = {"ardupilot": 10.0, "px4": 5.0}


def _flight(sitl: Sitl, tmp_path: Path) -> SitlFlight:
    return SitlFlight(sitl, tmp_path, batteries_wh=BATTERIES, speedup=SPEEDUP[sitl.autopilot])


@pytest.mark.sitl
@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_restart_within_failsafe_delay_resumes_the_episode(tmp_path, autopilot):
    require_sitl(autopilot)
    with Sitl(autopilot, speedup=SPEEDUP[autopilot]) as sitl:
        if autopilot == "px4":
            sitl.set_params({"COM_OBL_RC_ACT": 5})  # Hold: what the pre-flight check asks for
        run = _flight(sitl, tmp_path)
        try:
            first = run.companion("c1")
            start1 = run.kill_after_decision(first, 3)
            second = run.companion("c2")
            second.proc.wait(200)
            assert second.proc.returncode == 0, "\n".join(second.lines[-40:])
            run.emu.proc.wait(30)
        finally:
            run.stop()
    s2 = json.loads((tmp_path / "c2" / "summary.json").read_text())
    recs = read_jsonl(tmp_path / "c2" / "flight_log.jsonl")
    resumed = [r for r in recs if r.get("event") == "episode_resumed"]
    assert resumed and resumed[0]["t0_ms"] == start1["t0_ms"], [r.get("event") for r in recs]
    assert s2["completed"] and s2["t0_vehicle_s"] == start1["t0_ms"] / 1000.0
    emu = json.loads(run.emu_summary.read_text())
    for mine, theirs in zip(s2["flying_time_min"], [r["flying_time_min"] for r in emu["ruavs"]], strict=True):
        assert math.isclose(mine, theirs, abs_tol=0.01)
    assert math.isclose(s2["harvested_wh"], emu["harvested_wh"], rel_tol=0.01), (s2["harvested_wh"],
                                                                                 emu["harvested_wh"])


def _wait_disarmed(sitl: Sitl, wall_s: float) -> None:
    """Until the autopilot's HEARTBEAT on the companion's link (free while no companion runs) says
    it is disarmed."""
    conn = sitl.mavlink_connection(sitl.companion_url, source_system=250, source_component=190)

    def disarmed() -> bool:
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        return (hb is not None and hb.get_srcSystem() == sitl.sysid and hb.get_srcComponent() == 1
                and not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    try:
        wait_until(disarmed, wall_s, f"{sitl.autopilot} to land and disarm with no companion", poll_s=0)
    finally:
        conn.close()


@pytest.mark.sitl
def test_restart_after_px4_landed_refuses_to_rearm(tmp_path):
    require_sitl("px4")
    with Sitl("px4", speedup=SPEEDUP["px4"]) as sitl:
        run = _flight(sitl, tmp_path)
        try:
            first = run.companion("c1")
            run.kill_after_decision(first, 1)
            # COM_OBL_RC_ACT 0 and no RC: Position mode cannot run; PX4 descends, lands, disarms
            # (about 5 s + 11 m at 0.7 m/s + 15 s of vehicle time)
            _wait_disarmed(sitl, 3.0 * (5.0 + 11.0 / 0.7 + 15.0) / SPEEDUP["px4"] + 10.0)
            second = run.companion("c2")
            second.proc.wait(120)
            text = "\n".join(second.lines)
            assert second.proc.returncode == 1, text
            assert "not arming mid-episode" in text, text
            summary = json.loads((tmp_path / "c2" / "summary.json").read_text())
            assert "not arming mid-episode" in summary["failure"]
            sent = [r for r in read_jsonl(tmp_path / "c2" / "flight_log.jsonl") if r.get("event") == "armed"]
            assert not sent
        finally:
            run.stop()
