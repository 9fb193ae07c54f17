"""``tuav demo`` leaves no process behind when interrupted (Ctrl-C / SIGTERM), and rejects bad input."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from polling import wait_until

ROOT = Path(__file__).resolve().parents[1]


def children_of(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        # pid (comm) state ppid ...; comm may hold spaces, so split after the last ')'
        fields = stat[stat.rindex(")") + 2:].split()
        if int(fields[1]) == pid:
            out.append(int(d.name))
    return out


def alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2:].split()[0] != "Z"


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupted_demo_leaves_no_process_behind(tmp_path, sig):
    proc = subprocess.Popen([sys.executable, "-m", "sim.cli", "demo", "--speedup", "10", "--log-dir", str(tmp_path)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    kids: list[int] = []
    comp_log = tmp_path / "companion" / "flight_log.jsonl"
    try:
        def three_children() -> list[int]:
            found = children_of(proc.pid)
            return found if len(found) >= 3 else []

        kids = wait_until(three_children, 60.0, "the demo's three child processes", 0.2)
        assert len(kids) == 3, "the demo should run three child processes"
        # under way: links open, the companion has taken off
        wait_until(lambda: comp_log.exists() and '"event":"takeoff"' in comp_log.read_text(), 60.0,
                   "the companion to log its takeoff", 0.05)
        os.kill(proc.pid, sig)  # only the demo: the children are in their own process groups
        proc.wait(20)
        assert proc.returncode != 0
        # it stopped its children before it returned: gone, or zombies until init reaps them
        wait_until(lambda: not [k for k in kids if alive(k)], 5.0, "the demo's children to be gone")
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
        for k in kids:
            if alive(k):
                os.killpg(k, signal.SIGKILL)


def test_bad_fault_spec_is_a_user_error(tmp_path):
    r = subprocess.run([sys.executable, "-m", "sim.cli", "demo", "--faults", "loss=2", "--log-dir", str(tmp_path)],
                       cwd=ROOT, capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == 2 and "loss" in r.stderr and "Traceback" not in r.stderr


def test_policy_for_another_mission_is_refused_before_anything_starts(tmp_path):
    r = subprocess.run([sys.executable, "-m", "sim.cli", "demo", "--policy", str(ROOT / "policies" / "scenario-2.npz"),
                        "--log-dir", str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == 2 and "another mission" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "companion").exists()


def test_events_are_merged_sorted_and_routine_mock_lines_dropped(tmp_path):
    import json

    from sim.e2e.demo import merged_events

    comp = tmp_path / "companion"
    comp.mkdir()
    (comp / "flight_log.jsonl").write_text("\n".join(json.dumps(r) for r in [
        {"type": "decision", "k": 0, "t_vehicle_s": 7.0},
        {"type": "event", "event": "failsafe_heartbeat_lost", "t_vehicle_s": 61.5},
        {"type": "event", "event": "failsafe_cleared", "t_vehicle_s": 64.0},
    ]) + "\nnot json\n")
    mock = tmp_path / "mock.jsonl"
    mock.write_text("\n".join(json.dumps(r) for r in [
        {"t": 0.0, "event": "start"}, {"t": 60.0, "event": "fault_blackout_start"},
        {"t": 8.0, "event": "message_interval", "msg_id": 32},
        {"t": 30.0, "event": "bad_input_summary", "counts": {"x": 1}},
        {"t": 40.0, "event": "bad_input_summary", "counts": {"x": 2}},
    ]) + "\n")
    emu = {"events": [{"event": "ruav_left", "t_vehicle_s": 300.0}, {"event": "position_rate", "t_vehicle_s": 1.0}]}
    ev = merged_events(comp, {}, mock, emu)
    assert [(e["source"], e["event"]) for e in ev] == [
        ("mock", "bad_input_summary"), ("mock", "fault_blackout_start"), ("companion", "failsafe_heartbeat_lost"),
        ("companion", "failsafe_cleared"), ("ruavs", "ruav_left")]
    assert ev[0]["counts"] == {"x": 2} and ev[1]["t_vehicle_s"] == 60.0


def test_the_summary_folds_stream_pauses_into_one_line():
    from sim.commands.demo import format_summary

    pause = {"source": "companion", "event": "setpoint_stream_paused"}
    events = [{**pause, "t_vehicle_s": 100.0, "pause_s": 11.0}, {**pause, "t_vehicle_s": 200.0, "pause_s": 22.1},
              {"source": "companion", "event": "ruav_left", "t_vehicle_s": 250.0, "sysid": 12},
              {**pause, "t_vehicle_s": 300.0, "pause_s": 10.2}]
    out = {"e2e": {"events": events, "flying_time_min": [1.0], "harvested_wh": 0.5, "completed": True},
           "sim": {"flying_time_min": [1.0], "harvested_wh": 0.5},
           "run": {"mission": "m", "flavour": "px4", "seed": 0, "speedup": 100.0, "battery_wh": [30.0],
                   "start_cell": [0, 0], "wall_s": 1.0, "log_dir": "logs/x"}}
    lines = format_summary(out).splitlines()
    paused = [ln for ln in lines if "setpoint_stream_paused" in ln]
    assert len(paused) == 1 and "t=100.0 s" in paused[0] and "x3" in paused[0] and "longest 22.1" in paused[0]
    assert any("ruav_left" in ln and "sysid=12" in ln for ln in lines)
    assert lines.index(paused[0]) < next(i for i, ln in enumerate(lines) if "ruav_left" in ln)


def test_default_timeout_covers_the_longest_episode():
    from companion.core.mission import load_mission
    from sim.e2e.demo import default_timeout_s

    m = load_mission(ROOT / "mission_configs" / "scenario-1.yaml")
    longest_s = (100.0 - 20.0) / 50.0 * 3600.0  # full battery, no charging: a lower bound on the longest
    assert default_timeout_s(m, 100.0) > longest_s / 100.0
    assert default_timeout_s(m, 10.0) > 9 * default_timeout_s(m, 100.0) - 300


def test_auto_speedup_keeps_every_episode_of_the_shipped_missions_under_a_minute():
    from companion.core.mission import load_mission
    from sim.e2e.demo import (
        DEMO_FLIGHT_WALL_S,
        MIN_AUTO_SPEEDUP,
        TAKEOFF_AND_LANDING_S,
        auto_speedup,
        longest_episode_s,
    )

    assert auto_speedup(60.0 * 82.6) == MIN_AUTO_SPEEDUP  # seed 0: the usual 100x
    assert auto_speedup(60.0 * 102.5) == 120.0  # seed 6, the longest of the first 40
    for name in ("scenario-1", "scenario-2", "scenario-3"):
        longest_s = longest_episode_s(load_mission(ROOT / "mission_configs" / f"{name}.yaml"))
        assert longest_s == pytest.approx(80.0 / (50.0 - 3.1872) * 3600.0, abs=0.5)  # 80 Wh at 50 W - 3.187 W received
        s = auto_speedup(longest_s)
        assert s <= 120.0
        assert (longest_s + TAKEOFF_AND_LANDING_S) / s <= DEMO_FLIGHT_WALL_S


def test_a_fault_demo_says_when_its_blackout_is_too_short_for_the_failsafe_at_this_speedup():
    """Free-running, a blackout has no vehicle clock: the companion sees it after the heartbeat
    timeout (1.5 s) of wall time, so a 3 s one only at speed-ups up to 2."""
    from companion.core.mission import load_mission
    from sim.e2e.demo import DemoOptions, warn_if_blackout_hidden

    m = load_mission(ROOT / "mission_configs" / "scenario-1.yaml")
    said: list[str] = []
    warn_if_blackout_hidden(DemoOptions(faults="blackout=600:3", lockstep=False), m, 10.0, said.append)
    assert len(said) == 1 and "the 3 s one passes without a failsafe" in said[0] and "15 vehicle s" in said[0]
    for opt, speedup in ((DemoOptions(faults="blackout=600:3", lockstep=False), 1.9),
                         (DemoOptions(faults="loss=0.1", lockstep=False), 100.0)):
        warn_if_blackout_hidden(opt, m, speedup, said.append)
    assert len(said) == 1  # the failsafe can be seen there: no note
