"""The companion against the MAVLink mock vehicle and the rUAV emulator (processes on loopback, in
lockstep: vehicle time advances only when the emulator and the companion have handled each tick,
so a loaded machine changes nothing): both flavours fly a short mission to the end and match the
offline simulation; logs, .tlog, geofence and setpoint rate; signing with hostile bytes and an
unsigned intruder; pilot override, blackout, a command without ACK and a refused mode change."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from polling import wait_until

from companion.mavlink import mavlink, mavutil

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "mission_configs/scenario-1.yaml"
POLICY = ROOT / "policies/paper-protocol/scenario-1.npz"
BATTERIES = (21.5, 22.5, 23.5)  # Wh: a mission of a few vehicle minutes
HOME = "5,5"  # over cell (0, 0)

pytestmark = pytest.mark.timeout(240)

LOCKSTEP_STEP_S = 0.1  # vehicle seconds per tick, as in `tuav demo`


def free_udp_ports(n: int) -> list[int]:
    socks = []
    for _ in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        socks.append(s)
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def _tuav(*args):
    return [sys.executable, "-m", "sim.cli", *map(str, args)]


class Flight:
    """Mock vehicle + rUAV emulator + companion; every process in its own group, always killed."""

    def __init__(self, tmp: Path, flavour="px4", faults=None, key=None, companion_args=(),
                 mock_key=True, batteries=BATTERIES, one_link=False, mission=MISSION, lockstep=True):
        self.tmp = tmp
        # free-running (lockstep=False) only where nothing flies: the mock at its default 1x
        step = ["--lockstep", "1,0", "--lockstep-step-s", LOCKSTEP_STEP_S] if lockstep else []
        peer = ["--lockstep"] if lockstep else []
        self.p_ap, self.p_veh, self.p_ruav = free_udp_ports(3)
        self.log = tmp / "log"
        sign = ["--signing-key-file", key] if key else []
        mock = _tuav("mock-vehicle", "--link", f"udpout:127.0.0.1:{self.p_ap}", "--link",
                     f"udpout:127.0.0.1:{self.p_veh}", "--flavour", flavour,
                     *step,  # lockstep: the emulator (link 1) first, then the companion
                     "--mission", mission, "--home-ned", HOME, "--max-vehicle-s", 3600,
                     *(["--faults", faults] if faults else []), *(sign if mock_key else []))
        emu = _tuav("ruavs", "--mission", mission, "--vehicle", f"udpin:127.0.0.1:{self.p_veh}",
                    "--link", f"udpout:127.0.0.1:{self.p_ap if one_link else self.p_ruav}", *peer,
                    "--batteries", ",".join(map(str, batteries)), "--max-wall-s", 200, *sign)
        self.companion_cmd = _tuav(
            "companion", "--policy", POLICY, "--mission", mission, "--autopilot", f"udpin:127.0.0.1:{self.p_ap}",
            *([] if one_link else ["--ruav-link", f"udpin:127.0.0.1:{self.p_ruav}"]), "--log", self.log, "--json",
            "--connect-timeout", 20, "--ruav-wait", 20, *peer, *sign, *companion_args)
        self.procs: list[subprocess.Popen] = []
        self.mock_cmd, self.emu_cmd = mock, emu

    def __enter__(self):
        kw = {"cwd": ROOT, "start_new_session": True, "env": {**os.environ, "PYTHONUNBUFFERED": "1"}}
        self.comp = subprocess.Popen(self.companion_cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     **kw)
        self.procs.append(self.comp)
        for name, cmd in (("mock", self.mock_cmd), ("emu", self.emu_cmd)):
            with open(self.tmp / f"{name}.err", "w") as err:
                self.procs.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, **kw))
        return self

    def wait(self, timeout=200.0):
        try:
            out, err = self.comp.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self._kill()
            out, err = self.comp.communicate()
            pytest.fail(f"companion did not finish in {timeout} s; stderr:\n{err[-3000:]}")
        self.rc, self.stdout, self.stderr = self.comp.returncode, out, err
        self.summary = json.loads((self.log / "summary.json").read_text())
        return self

    def _kill(self):
        for p in self.procs:
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGTERM)
        t_end = time.monotonic() + 5
        for p in self.procs:
            try:
                p.wait(max(0.1, t_end - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()

    def __exit__(self, *exc):
        self._kill()

    def events(self):
        return [e["event"] for e in self.summary["events"]]

    def decisions(self):
        recs = [json.loads(x) for x in (self.log / "flight_log.jsonl").read_text().splitlines()]
        return [r for r in recs if r["type"] == "decision"]


def offline(start_cell=(0, 0), batteries=BATTERIES) -> dict:
    r = subprocess.run(_tuav("simulate", "--mission", MISSION, "--policy", POLICY, "--batteries",
                             ",".join(map(str, batteries)), "--start-cell", ",".join(map(str, start_cell)), "--json"),
                       check=True, capture_output=True, text=True, cwd=ROOT, timeout=120)
    return json.loads(r.stdout)


def read_tlog(path: Path):
    t = mavutil.mavlink_connection(str(path))
    out = []
    while True:
        m = t.recv_match()
        if m is None:
            return out
        out.append(m)


def _check_flight(f: Flight, flavour: str):
    assert f.rc == 0, f.stderr[-3000:]
    s = f.summary
    assert s["completed"] is True and s["flavour"] == flavour and s["failure"] is None, s["events"][-12:]
    assert json.loads(f.stdout)["flying_time_min"] == s["flying_time_min"]
    sim = offline()
    assert s["flying_time_source"] == ["LEFT_S"] * 3
    assert np.allclose(s["flying_time_min"], sim["flying_time_min"], atol=0.25), (s["flying_time_min"], sim)
    assert s["harvested_wh"] == pytest.approx(sim["harvested_wh_total"], rel=0.10, abs=0.05)
    assert s["initial_batteries_wh"] == pytest.approx(list(BATTERIES), abs=0.03)
    # The companion streams 15 Hz of vehicle time; in lockstep no scheduling stall can drop one, so
    # the rate is the schedule's on the 0.1 s tick grid (at most two sends per tick).
    assert 14.0 <= s["setpoint_rate_hz_vehicle"] <= 16.0
    assert s["max_setpoint_gap_vehicle_s"] <= 2 * LOCKSTEP_STEP_S, s["links"]["autopilot"]
    assert {"armed", "takeoff", "in_control", "episode_start", "mission_over", "landing"} <= set(f.events())
    dec = f.decisions()
    assert len(dec) == s["decisions"] >= 3
    assert [d["k"] for d in dec] == list(range(len(dec)))
    # one decision every T = 20 s of vehicle time, from t0, at the reports for that time (the tick
    # they are answered in; a decision taken at its deadline, 0.5 s late, would mean a lost report)
    t_ep = np.array([d["t_episode_s"] for d in dec])
    late = t_ep - 20.0 * np.arange(len(dec))
    assert np.all(np.abs(late) <= LOCKSTEP_STEP_S + 1e-6), late
    assert all(d["trigger"] == "reports" for d in dec)
    assert all(d["sent"] for d in dec)
    # the .tlog holds both directions and every setpoint is inside the geofence
    msgs = read_tlog(f.log / "flight.tlog")
    sps = [m for m in msgs if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and m.get_srcSystem() == 191]
    assert len(sps) == s["setpoints_sent"] > 100
    assert all(-2 <= m.x <= 32 and -2 <= m.y <= 32 and -50 <= m.z <= -2 for m in sps)
    assert all(m.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED for m in sps)
    assert any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 for m in msgs)
    assert any(m.get_type() == "BATTERY_STATUS" and m.get_srcSystem() == 11 for m in msgs)
    cmds = [m for m in msgs if m.get_type() == "COMMAND_LONG" and m.get_srcSystem() == 191]
    assert any(m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM for m in cmds)


def _inject_hostile(port: int, key_ok: bool):
    """100,000 random bytes, then an unsigned HEARTBEAT of a second 'autopilot', into the companion's port."""
    rng = np.random.default_rng(np.random.SeedSequence(99))
    junk = rng.integers(0, 256, 100_000, dtype=np.uint8).tobytes()
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for i in range(0, len(junk), 1000):
            s.sendto(junk[i:i + 1000], ("127.0.0.1", port))
            time.sleep(0.001)  # paces the sender: loopback UDP drops datagrams when the receiver's buffer is full
        mav = mavlink.MAVLink(None, srcSystem=42, srcComponent=1)
        hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                               mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 3 << 16, 4, 3)
        sp = mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 3576, 99, 99, -5, 0, 0, 0, 0, 0, 0, 0, 0)
        for _ in range(5):
            s.sendto(hb.pack(mav), ("127.0.0.1", port))
            s.sendto(sp.pack(mav), ("127.0.0.1", port))
            time.sleep(0.005)  # paces the sender: loopback UDP drops datagrams when the receiver's buffer is full
    finally:
        s.close()


def _wait_for_log(f: Flight, text: str, what: str, timeout_s=60.0):
    """Until the companion's flight log holds ``text``, or the companion has ended (f.wait() then
    says how)."""
    path = f.log / "flight_log.jsonl"
    wait_until(lambda: (path.exists() and text in path.read_text()) or f.comp.poll() is not None, timeout_s,
               f"the companion to log {what}", 0.05)


def _wait_for_event(f: Flight, kind: str, timeout_s=60.0):
    _wait_for_log(f, f'"event":"{kind}"', f"its {kind} event", timeout_s)


def test_px4_signed_flight_with_hostile_input(tmp_path):
    key = tmp_path / "key"
    key.write_text("a shared secret for this test\n")
    with Flight(tmp_path, "px4", key=key) as f:
        _wait_for_event(f, "episode_start")
        _inject_hostile(f.p_ap, key_ok=False)
        f.wait()
    _check_flight(f, "px4")
    links = f.summary["links"]["autopilot"]
    assert links["bad_frames"] + links["unknown_frames"] > 50
    assert links["signing"]["rejected"] >= 3  # the unsigned intruder's 10 frames (UDP may drop a few)
    assert f.summary["ignored"]["second_autopilot"] == 0  # it never got past the signature check
    assert "a shared secret" not in (f.log / "flight_log.jsonl").read_text() + f.stderr


def test_ardupilot_flight_matches_offline(tmp_path):
    with Flight(tmp_path, "ardupilot") as f:
        _wait_for_event(f, "episode_start")
        _inject_hostile(f.p_ap, key_ok=True)  # unsigned run: the second autopilot is seen and ignored
        f.wait()
    _check_flight(f, "ardupilot")
    assert f.summary["ignored"]["second_autopilot"] >= 1
    assert "second_autopilot_ignored" in f.events()


def test_ruavs_on_the_autopilot_link(tmp_path):
    """Without --ruav-link the rUAVs' reports come in (and EP_START goes out) on the autopilot link."""
    with Flight(tmp_path, "px4", one_link=True) as f:
        f.wait()
    _check_flight(f, "px4")
    assert "ruav" not in f.summary["links"]


def test_on_end_hold(tmp_path):
    """deployment.on_end: hold -> PX4 AUTO.LOITER at the end, no landing command."""
    mission = tmp_path / "hold.yaml"
    mission.write_text(MISSION.read_text().replace("on_end: land", "on_end: hold"))
    with Flight(tmp_path, "px4", mission=mission) as f:
        f.wait()
    assert f.rc == 0 and f.summary["completed"] is True, f.stderr[-2000:]
    assert "holding" in f.events() and "landing" not in f.events()
    msgs = read_tlog(f.log / "flight.tlog")
    cmds = [m for m in msgs if m.get_type() == "COMMAND_LONG" and m.get_srcSystem() == 191]
    assert not any(m.command == mavlink.MAV_CMD_NAV_LAND for m in cmds)
    last = [m for m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1][-1]
    assert mavutil.mode_string_v10(last) == "LOITER" and last.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_pilot_override_stops_commanding(tmp_path):
    with Flight(tmp_path, "px4", faults="override=60") as f:
        f.wait()
    s = f.summary
    assert f.rc == 0 and s["completed"] is False and s["pilot_override"] is True, f.stderr[-2500:]
    ev = next(e for e in s["events"] if e["event"] == "pilot_override")
    # the override at 60 s, seen by the next HEARTBEAT (stamped with the newest timestamp before it)
    assert 60.0 - LOCKSTEP_STEP_S <= ev["t_vehicle_s"] <= 61.0 + LOCKSTEP_STEP_S
    msgs = read_tlog(f.log / "flight.tlog")
    # after the first HEARTBEAT showing POSCTL once in OFFBOARD, not one setpoint or command went out
    hb = [(i, (m.custom_mode >> 16) & 0xFF) for i, m in enumerate(msgs)
          if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1]
    first_offboard = next(i for i, main in hb if main == 6)
    i = next(i for i, main in hb if i > first_offboard and main == 3)
    later = [m.get_type() for m in msgs[i + 1:] if m.get_srcSystem() == 191]
    assert "SET_POSITION_TARGET_LOCAL_NED" not in later and "COMMAND_LONG" not in later
    assert all(d["sent"] is False for d in f.decisions() if d["t_vehicle_s"] > ev["t_vehicle_s"])


def test_blackout_triggers_failsafe_and_mission_resumes(tmp_path):
    # in lockstep the ticks go on through the blackout: the failsafe is timed in vehicle time
    with Flight(tmp_path, "px4", faults="blackout=80:3") as f:
        f.wait()
    s = f.summary
    assert f.rc == 0 and s["completed"] is True, f.stderr[-2000:]
    # The blackout's own failsafe: the first after 80 s (a dict of events kept the last of each kind,
    # so a later stall-induced one on a busy machine hid it).
    lost = next(e for e in s["events"] if e["event"] == "failsafe_heartbeat_lost" and e["t_vehicle_s"] > 80.0)
    # last heartbeat <= 1 s before, then 1.5 s (to the tick)
    assert 80.0 - 1.0 + 1.5 < lost["t_vehicle_s"] <= 80.0 + 1.0 + 1.5 + LOCKSTEP_STEP_S, (lost, f.stderr[-2500:])
    assert any(e["event"] == "failsafe_cleared" and e["t_vehicle_s"] > lost["t_vehicle_s"] for e in s["events"]), \
        f.stderr[-2500:]


def test_command_without_ack_fails_clearly(tmp_path):
    with Flight(tmp_path, "px4", faults="nak=arm", companion_args=("--quiet",)) as f:
        f.wait(timeout=60)
    assert f.rc == 1 and "arm: no COMMAND_ACK" in f.stderr and "attempts" in f.stderr
    assert f.summary["completed"] is False and "arm" in f.summary["failure"]
    msgs = read_tlog(f.log / "flight.tlog")
    arms = [m for m in msgs if m.get_type() == "COMMAND_LONG" and m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    assert len(arms) == 4  # failsafe.command_retries = 3 resends
    assert not any(m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" for m in msgs)


def test_refused_mode_change_is_reported(tmp_path):
    with Flight(tmp_path, "px4", faults="refuse_mode=offboard") as f:
        f.wait(timeout=90)
    assert f.rc == 1 and "refused" in f.summary["failure"] and "OFFBOARD" in f.summary["failure"]
    assert f.events().count("mode_change_refused") == 1


def test_signing_mismatch_is_refused_at_connect(tmp_path):
    key = tmp_path / "key"
    key.write_text("companion only")
    # free-running: a lockstep mock would send nothing before its (signed) peers answer its first tick
    with Flight(tmp_path, "px4", key=key, mock_key=False, companion_args=("--connect-timeout", 3),
                lockstep=False) as f:
        f.wait(timeout=60)
    assert f.rc == 2 and "no PX4/ArduPilot HEARTBEAT" in f.stderr
    assert f.summary["links"]["autopilot"]["signing"]["rejected"] > 0


@pytest.mark.parametrize("sig,code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_stops_streaming_and_exits_cleanly(tmp_path, sig, code):
    with Flight(tmp_path, "px4") as f:
        _wait_for_event(f, "episode_start")
        _wait_for_log(f, '"type":"decision"', "a decision")  # mid-episode, streaming setpoints
        f.comp.send_signal(sig)
        f.wait(timeout=15)
    assert f.rc == code, f.stderr[-2000:]
    s = f.summary
    assert s["completed"] is False and "interrupted" in f.events()
    assert s["failure"] == f"interrupted by {signal.Signals(sig).name}"
    assert "Traceback" not in f.stderr
