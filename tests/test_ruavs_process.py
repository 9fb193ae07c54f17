"""``tuav ruavs`` as a process: a fake vehicle (pymavlink udpout sending LOCAL_POSITION_NED with vehicle
timestamps) and a fake companion (udpin on the rUAV link, sending EP_START)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from companion.core import grid
from companion.core.mission import load_mission
from companion.core.power import received_power_w
from companion.mavlink import mavlink, mavutil
from companion.ruav_telemetry import decode_battery_status
from sim.standins.netutil import free_udp_ports

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "mission_configs" / "scenario-1.yaml"
SPEEDUP = 50.0
POS_HZ = 50.0


def start_emulator(tmp_path, vehicle_port, link_port, batteries, extra=()):
    cmd = [sys.executable, "-m", "sim.cli", "ruavs", "--mission", str(MISSION),
           "--vehicle", f"udpin:127.0.0.1:{vehicle_port}", "--link", f"udpout:127.0.0.1:{link_port}",
           "--batteries", ",".join(repr(b) for b in batteries), "--speedup", str(SPEEDUP),
           "--summary-json", str(tmp_path / "summary.json"), "--max-wall-s", "60", *extra]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def stop(proc):
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)


class FakeRun:
    """Drives the fake vehicle and the fake companion until the emulator exits (bounded in wall time)."""

    def __init__(self, vehicle_port, link_port, hover_ned, t0_s=10.0, key=None, hostile_bytes=0, seed=0, inject=None):
        self.vehicle = mavutil.mavlink_connection(f"udpout:127.0.0.1:{vehicle_port}", source_system=1,
                                                  source_component=1)
        self.comp = mavutil.mavlink_connection(f"udpin:127.0.0.1:{link_port}", source_system=191,
                                               source_component=191)
        if key is not None:
            from companion.signing import enable_signing

            enable_signing(self.vehicle, key)
            enable_signing(self.comp, key)
        self.hover = hover_ned
        self.t0_s = t0_s
        self.hostile = hostile_bytes
        self.inject = inject  # called once at vehicle time 2 s
        self.rng = np.random.default_rng(seed)
        self.reports: dict[int, list[tuple[float, object]]] = {}
        self.left_s: dict[int, float] = {}
        self.interval_requests: list = []
        self.hb_kinds: set = set()

    def run(self, proc, wall_limit_s=40.0):
        # Hold vehicle time at 0 until the emulator is up (its first SET_MESSAGE_INTERVAL request).
        ready_by = time.monotonic() + 20.0
        while not self.interval_requests and time.monotonic() < ready_by and proc.poll() is None:
            self.vehicle.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0,
                                            mavlink.MAV_STATE_ACTIVE)
            time.sleep(0.05)  # paces the sender: a HEARTBEAT every 50 ms until the emulator asks (bounded above)
            while (m := self.vehicle.recv_msg()) is not None:
                self._on_vehicle(m, 0.0)
        wall0 = time.monotonic()
        next_sample = 0.0
        next_hb = 0.0
        next_ep = self.t0_s
        sent_hostile = False
        while time.monotonic() - wall0 < wall_limit_s and proc.poll() is None:
            tv = (time.monotonic() - wall0) * SPEEDUP
            while next_sample <= tv:
                if next_sample >= next_hb:
                    self.vehicle.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0,
                                                    mavlink.MAV_STATE_ACTIVE)
                    next_hb += 1.0
                x, y, z = self.hover
                self.vehicle.mav.local_position_ned_send(round(next_sample * 1000), x, y, z, 0, 0, 0)
                next_sample += 1.0 / POS_HZ
            if self.hostile and not sent_hostile and tv > 3.0:
                sent_hostile = True
                junk = self.rng.integers(0, 256, self.hostile, dtype=np.uint8).tobytes()
                for k in range(0, len(junk), 500):
                    self.vehicle.write(junk[k:k + 500])
                    self.comp.write(junk[k:k + 500]) if self.comp.last_address else None
            if self.inject is not None and tv > 2.0:
                self.inject()
                self.inject = None
            if tv >= next_ep:
                self.comp.mav.named_value_int_send(int(self.t0_s * 1000), b"EP_START", 1)
                next_ep += 1.0
            for conn, sink in ((self.vehicle, self._on_vehicle), (self.comp, self._on_comp)):
                while (m := conn.recv_msg()) is not None:
                    sink(m, tv)
            time.sleep(0.001)  # paces the sender: this fake vehicle's telemetry goes out on the wall clock

    def _on_vehicle(self, m, tv):
        if m.get_type() == "COMMAND_LONG" and m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            self.interval_requests.append((m.param1, m.param2))
            self.vehicle.mav.command_ack_send(m.command, mavlink.MAV_RESULT_ACCEPTED)

    def _on_comp(self, m, tv):
        sid = m.get_srcSystem()
        if m.get_type() == "BATTERY_STATUS":
            self.reports.setdefault(sid, []).append((tv, m))
        elif m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "LEFT_S":
            self.left_s[sid] = m.value
        elif m.get_type() == "HEARTBEAT":
            self.hb_kinds.add((sid, m.type, m.autopilot))


@pytest.fixture(scope="module")
def mission():
    return load_mission(MISSION)


def _expected(mission, battery0, hover):
    pos = np.array([[*grid.cell_setpoint_ned(mission, c)[:2], -mission.deployment.ruav_altitude_m]
                    for c in mission.ruav_cell_indices])
    pr = received_power_w(mission, np.linalg.norm(pos - np.array(hover), axis=1))
    b = mission.battery
    fly_s = (np.array(battery0) - b.reserve_wh) / (b.consumption_w - pr) * 3600.0
    return pr, fly_s


def test_emulator_reports_drain_harvest_and_leaving(tmp_path, mission):
    vp, lp = free_udp_ports(2)
    batteries = [20.4, 20.9, 21.3]
    hover = grid.cell_setpoint_ned(mission, mission.ruav_cell_indices[0])
    proc = start_emulator(tmp_path, vp, lp, batteries)
    try:
        fake = FakeRun(vp, lp, hover)
        fake.run(proc)
        _out, err = proc.communicate(timeout=10)
    finally:
        stop(proc)
    assert proc.returncode == 0, err
    summary = json.loads((tmp_path / "summary.json").read_text())
    pr, fly_s = _expected(mission, batteries, hover)
    sids = list(mission.deployment.ruav_system_ids)
    # It asked the vehicle for LOCAL_POSITION_NED at the configured rate.
    assert fake.interval_requests and fake.interval_requests[0][0] == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    for i, sid in enumerate(sids):
        r = summary["ruavs"][i]
        assert r["flying_time_min"] * 60 == pytest.approx(fly_s[i], abs=0.05)
        assert r["harvested_wh"] == pytest.approx(pr[i] * fly_s[i] / 3600.0, rel=1e-3)
        assert fake.left_s[sid] == pytest.approx(fly_s[i], abs=0.05)
        reps = fake.reports[sid]
        # Before t0 the batteries do not move; every report decodes to within 0.03 Wh of the truth.
        before = [m for tv, m in reps if tv < fake.t0_s - 0.5]
        assert before and all(abs(decode_battery_status(m, 100.0).battery_wh - batteries[i]) < 0.015 for m in before)
        gone = [(tv, m) for tv, m in reps if decode_battery_status(m, 100.0).gone]
        assert 1 <= len(gone) <= 3  # EMERGENCY a few times, then silence
        assert reps[-1][1].charge_state == mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY
        # A report carries the battery of the whole vehicle second it was sent at, within the encoding's
        # 0.028 Wh steps. It is received later than that (by how much depends on the machine's load, the
        # vehicle running 50x faster than the wall), so the second is not read off the time of receipt:
        # each report must match some whole second at or before its receipt, and these seconds must not
        # go back from report to report.
        last_w = fake.t0_s
        checked = 0
        for tv, m in reps:
            if fake.t0_s + 4.0 < tv < fake.t0_s + fly_s[i] - 1.0:
                got = decode_battery_status(m, 100.0).battery_wh
                fits = [w for w in np.arange(last_w, np.floor(tv) + 1.0)
                        if abs(got - (batteries[i] - (50.0 - pr[i]) * (w - fake.t0_s) / 3600.0)) < 0.0145]
                assert fits, f"rUAV {sid}: {got} Wh at vehicle {tv:.2f} s fits no whole second since {last_w}"
                last_w = fits[0]
                checked += 1
        assert checked > 0.5 * (fly_s[i] - 5.0)  # about one report per vehicle second was checked
        assert (sid, mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC) in fake.hb_kinds
    assert summary["t0_s"] == pytest.approx(fake.t0_s)
    assert summary["harvested_wh"] == pytest.approx(sum(r["harvested_wh"] for r in summary["ruavs"]))


def test_emulator_survives_random_bytes(tmp_path, mission):
    vp, lp = free_udp_ports(2)
    batteries = [20.3, 20.5, 20.6]
    hover = grid.cell_setpoint_ned(mission, 4)
    proc = start_emulator(tmp_path, vp, lp, batteries)
    try:
        fake = FakeRun(vp, lp, hover, hostile_bytes=100_000, seed=1)
        fake.run(proc)
        proc.communicate(timeout=10)
    finally:
        stop(proc)
    assert proc.returncode == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    _, fly_s = _expected(mission, batteries, hover)
    assert summary["counters"]["bad_data"] > 0
    for i, r in enumerate(summary["ruavs"]):
        assert r["flying_time_min"] * 60 == pytest.approx(fly_s[i], abs=0.05)


def test_signed_emulator_drops_unsigned_and_talks_signed(tmp_path, mission):
    key_file = tmp_path / "key"
    key_file.write_text("correct horse battery staple\n")
    from companion.signing import load_signing_key

    key = load_signing_key(key_file)
    vp, lp = free_udp_ports(2)
    batteries = [20.3, 20.5, 20.6]
    hover = grid.cell_setpoint_ned(mission, 4)
    proc = start_emulator(tmp_path, vp, lp, batteries, extra=["--signing-key-file", str(key_file)])
    try:
        # An unsigned intruder on the vehicle link claims the charger is far away at a later time.
        intruder = mavutil.mavlink_connection(f"udpout:127.0.0.1:{vp}", source_system=1, source_component=1)

        def inject():
            for k in range(50):
                intruder.mav.local_position_ned_send(5000 + k * 10, 500.0, 500.0, -11.0, 0, 0, 0)

        fake = FakeRun(vp, lp, hover, key=key, inject=inject)
        fake.run(proc)
        proc.communicate(timeout=10)
    finally:
        stop(proc)
    assert proc.returncode == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["signing"]["vehicle"]["rejected"] >= 50
    assert summary["signing"]["vehicle"]["good_signature"] > 0
    _, fly_s = _expected(mission, batteries, hover)
    for i, r in enumerate(summary["ruavs"]):
        assert r["flying_time_min"] * 60 == pytest.approx(fly_s[i], abs=0.05)
    assert set(fake.left_s) == set(mission.deployment.ruav_system_ids)  # the signed companion heard them
    assert "correct horse" not in (tmp_path / "summary.json").read_text()


def test_bad_batteries_argument_exits_2(tmp_path):
    r = subprocess.run([sys.executable, "-m", "sim.cli", "ruavs", "--mission", str(MISSION), "--vehicle",
                        "udpin:127.0.0.1:1", "--link", "udpout:127.0.0.1:1", "--batteries", "90,abc,70"],
                       check=False, cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "--batteries" in r.stderr and "Traceback" not in r.stderr
