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
import signal
import time
from pathlib import Path

import pytest

from companion import autopilot_params
from companion.mavlink import mavlink, mavutil
from sim.demo import Children, _read_jsonl, _tuav
from sim.standins.sitl import Sitl
from tests.sitl_support import require_sitl

ROOT = Path(__file__).resolve().parents[1]
MISSION = str(ROOT / "mission_configs" / "scenario-1.yaml")
BATTERIES = "22.5,21.5,23.5"
SPEEDUP = {"ardupilot": 10.0, "px4": 5.0}
RUAV_PORT = 14600


def _wait(pred, wall_s):
    deadline = time.monotonic() + wall_s
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(0.1)
    return pred()


def _set_px4_param(sitl: Sitl, name: str, value: int) -> None:
    def body():
        c = mavutil.mavlink_connection(sitl.second_url, source_system=250, source_component=190)
        try:
            c.wait_heartbeat(timeout=10)
            for _ in range(5):
                c.mav.param_set_send(sitl.sysid, 1, name.encode(),
                                     autopilot_params.encode("px4", value, mavlink.MAV_PARAM_TYPE_INT32),
                                     mavlink.MAV_PARAM_TYPE_INT32)
                m = c.recv_match(type="PARAM_VALUE", blocking=True, timeout=2)
                if m is not None and m.param_id == name:
                    return autopilot_params.decode("px4", m.param_value, m.param_type)
            return None
        finally:
            c.close()
    assert sitl.in_namespace(body) == value


class Run:
    def __init__(self, sitl: Sitl, tmp_path: Path):
        self.sitl, self.tmp = sitl, tmp_path
        self.children = Children()
        self.emu_summary = tmp_path / "ruavs.json"
        sp = f"{SPEEDUP[sitl.autopilot]:g}"
        self.emu = self.children.start("ruavs", sitl.nsenter_argv(_tuav(
            "ruavs", "--mission", MISSION, "--vehicle", sitl.second_url, "--link", f"udpout:127.0.0.1:{RUAV_PORT}",
            "--batteries", BATTERIES, "--speedup", sp, "--summary-json", str(self.emu_summary),
            "--max-wall-s", "300")), tmp_path)

    def companion(self, name: str):
        return self.children.start(name, self.sitl.nsenter_argv(_tuav(
            "companion", "--policy", str(ROOT / "policies" / "scenario-1.npz"), "--mission", MISSION,
            "--autopilot", self.sitl.companion_url, "--ruav-link", f"udpin:127.0.0.1:{RUAV_PORT}",
            "--log", str(self.tmp / name))), self.tmp)

    def kill_after_decision(self, child, log: Path, k: int) -> dict:
        assert _wait(lambda: any(r.get("type") == "decision" and r.get("k", -1) >= k for r in _read_jsonl(log)),
                     150.0), "\n".join(child.lines[-30:])
        child.proc.send_signal(signal.SIGKILL)
        child.proc.wait(5)
        return next(r for r in _read_jsonl(log) if r.get("event") == "episode_start")


@pytest.mark.sitl
@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_restart_within_failsafe_delay_resumes_the_episode(tmp_path, autopilot):
    require_sitl(autopilot)
    with Sitl(autopilot, speedup=SPEEDUP[autopilot]) as sitl:
        if autopilot == "px4":
            _set_px4_param(sitl, "COM_OBL_RC_ACT", 5)  # Hold: what the pre-flight check asks for
        run = Run(sitl, tmp_path)
        try:
            first = run.companion("c1")
            start1 = run.kill_after_decision(first, tmp_path / "c1" / "flight_log.jsonl", 3)
            second = run.companion("c2")
            second.proc.wait(200)
            assert second.proc.returncode == 0, "\n".join(second.lines[-40:])
            run.emu.proc.wait(30)
        finally:
            run.children.stop_all()
    s2 = json.loads((tmp_path / "c2" / "summary.json").read_text())
    recs = _read_jsonl(tmp_path / "c2" / "flight_log.jsonl")
    resumed = [r for r in recs if r.get("event") == "episode_resumed"]
    assert resumed and resumed[0]["t0_ms"] == start1["t0_ms"], [r.get("event") for r in recs]
    assert s2["completed"] and s2["t0_vehicle_s"] == start1["t0_ms"] / 1000.0
    emu = json.loads(run.emu_summary.read_text())
    for mine, theirs in zip(s2["flying_time_min"], [r["flying_time_min"] for r in emu["ruavs"]], strict=True):
        assert math.isclose(mine, theirs, abs_tol=0.01)
    assert math.isclose(s2["harvested_wh"], emu["harvested_wh"], rel_tol=0.01), (s2["harvested_wh"],
                                                                                 emu["harvested_wh"])


@pytest.mark.sitl
def test_restart_after_px4_landed_refuses_to_rearm(tmp_path):
    require_sitl("px4")
    with Sitl("px4", speedup=SPEEDUP["px4"]) as sitl:
        run = Run(sitl, tmp_path)
        try:
            first = run.companion("c1")
            run.kill_after_decision(first, tmp_path / "c1" / "flight_log.jsonl", 1)
            # COM_OBL_RC_ACT 0 and no RC: Position mode cannot run; PX4 descends, lands, disarms
            time.sleep((5.0 + 11.0 / 0.7 + 15.0) / SPEEDUP["px4"])
            second = run.companion("c2")
            second.proc.wait(120)
            text = "\n".join(second.lines)
            assert second.proc.returncode == 1, text
            assert "not arming mid-episode" in text, text
            summary = json.loads((tmp_path / "c2" / "summary.json").read_text())
            assert "not arming mid-episode" in summary["failure"]
            sent = [r for r in _read_jsonl(tmp_path / "c2" / "flight_log.jsonl") if r.get("event") == "armed"]
            assert not sent
        finally:
            run.children.stop_all()
