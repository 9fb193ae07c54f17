"""A companion killed mid-mission and restarted resumes the running episode (companion/
episode_resume.py): the same t0 and decision phase, from the rUAVs' own episode record, and a
summary whose totals match the emulator's. Mock vehicle, ArduPilot flavour (GUIDED holds the last
target while no companion runs, as ArduCopter SITL with FS_GCS_ENABLE 0 does). In lockstep: while
no companion answers its ticks the vehicle waits, and the restarted one answers them again."""

from __future__ import annotations

import json
import math
import signal
from pathlib import Path

import pytest

from sim.e2e.demo import Children, read_jsonl, tuav_argv
from sim.e2e.sitl_fault_runs import wait_until
from sim.standins.netutil import free_udp_ports

ROOT = Path(__file__).resolve().parents[1]
MISSION = str(ROOT / "mission_configs" / "scenario-1.yaml")
BATTERIES = "22.5,21.5,23.5"  # a short episode: 1.8-4.2 min


def _companion(children, name, log, p_comp, p_ruav, tmp_path):
    return children.start(name, tuav_argv("companion", "--policy", str(ROOT / "policies" / "scenario-1.npz"),
                                      "--mission", MISSION, "--autopilot", f"udpin:127.0.0.1:{p_comp}",
                                      "--ruav-link", f"udpin:127.0.0.1:{p_ruav}", "--log", str(log),
                                      "--lockstep"), tmp_path)


def test_restart_mid_mission_resumes_the_episode(tmp_path):
    p_comp, p_emu, p_ruav = free_udp_ports(3)
    emu_summary = tmp_path / "ruavs.json"
    children = Children()
    try:
        children.start("mock", tuav_argv("mock-vehicle", "--link", f"udpout:127.0.0.1:{p_comp}", "--link",
                                     f"udpout:127.0.0.1:{p_emu}", "--flavour", "ardupilot", "--lockstep", "1,0",
                                     "--lockstep-step-s", "0.1", "--mission", MISSION, "--max-vehicle-s", "3000"),
                       tmp_path)
        emu = children.start("ruavs", tuav_argv("ruavs", "--mission", MISSION, "--vehicle", f"udpin:127.0.0.1:{p_emu}",
                                            "--link", f"udpout:127.0.0.1:{p_ruav}", "--batteries", BATTERIES,
                                            "--lockstep", "--summary-json", str(emu_summary),
                                            "--max-wall-s", "200"), tmp_path)
        first = _companion(children, "companion1", tmp_path / "c1", p_comp, p_ruav, tmp_path)
        log1 = tmp_path / "c1" / "flight_log.jsonl"
        # kill it after decision 3 (60 vehicle s into the episode), while airborne
        assert wait_until(lambda: any(r.get("type") == "decision" and r.get("k", -1) >= 3 for r in read_jsonl(log1)),
                     90.0), "the first companion never reached decision 3"
        first.proc.send_signal(signal.SIGKILL)
        first.proc.wait(5)
        start1 = next(r for r in read_jsonl(log1) if r.get("event") == "episode_start")
        k_before = max(r["k"] for r in read_jsonl(log1) if r.get("type") == "decision")
        second = _companion(children, "companion2", tmp_path / "c2", p_comp, p_ruav, tmp_path)
        second.proc.wait(150)
        assert second.proc.returncode == 0, "\n".join(second.lines[-30:])
        emu.proc.wait(30)
    finally:
        children.stop_all()
    s2 = json.loads((tmp_path / "c2" / "summary.json").read_text())
    recs2 = read_jsonl(tmp_path / "c2" / "flight_log.jsonl")
    resumed = [r for r in recs2 if r.get("event") == "episode_resumed"]
    assert resumed and not [r for r in recs2 if r.get("event") == "episode_start"]
    assert resumed[0]["t0_ms"] == start1["t0_ms"] and s2["t0_vehicle_s"] == start1["t0_ms"] / 1000.0
    decisions = [r for r in recs2 if r.get("type") == "decision"]
    assert decisions[0]["k"] > k_before  # no decision re-taken, none re-phased:
    for d in decisions:
        assert d["t_episode_s"] == pytest.approx(d["k"] * 20.0, abs=0.6)
    emu_out = json.loads(emu_summary.read_text())
    assert s2["completed"] and s2["initial_batteries_wh"] == [22.5, 21.5, 23.5]
    for mine, theirs in zip(s2["flying_time_min"], [r["flying_time_min"] for r in emu_out["ruavs"]], strict=True):
        assert math.isclose(mine, theirs, abs_tol=0.01)
    assert math.isclose(s2["harvested_wh"], emu_out["harvested_wh"], rel_tol=0.01), (s2["harvested_wh"],
                                                                                      emu_out["harvested_wh"])
