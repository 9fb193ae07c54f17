"""``make bench`` (companion): the companion's decision path in isolation, over real UDP on loopback.

A scripted vehicle and three scripted rUAVs in this process feed a Controller (real links, real
pymavlink parsing, real socket sends, flight log on disk): for every decision, a position at the
decision time, then the three BATTERY_STATUS reports. Latency = from the parse of the last report
to the setpoint written to the socket (what the flight log's ``latency_us`` records). Without the
other processes of the demo competing for the CPU, this is the code path's own cost; the demo's
figure (bench_e2e) adds the OS scheduling of a loaded 2-core machine.
"""

from __future__ import annotations

import os
import socket
import tempfile
import time
import timeit
from pathlib import Path

import numpy as np

from companion import autopilot as ap
from companion.control_state import State
from companion.controller import Controller, Options
from companion.core.mission import load_mission
from companion.core.policy_file import load_policy
from companion.flight_log import FlightLog
from companion.link import open_link
from companion.mavlink import mavlink
from companion.ruav_telemetry import battery_status_fields

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "mission_configs/scenario-1.yaml"
POLICY = ROOT / "policies/paper-protocol/scenario-1.npz"
DECISIONS = 2000


def _port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def run() -> dict:
    m = load_mission(MISSION)
    policy = load_policy(POLICY, m)
    # vehicle time jumps one decision period (20 s) from step to step, with the rUAVs' reports only
    # at the decisions: a telemetry timeout longer than that keeps them from going stale meanwhile
    m = m.replace("failsafe", ruav_telemetry_timeout_s=3.0 * m.step_s)
    p_ap, p_ru = _port(), _port()
    ap_link = open_link(f"udpin:127.0.0.1:{p_ap}", "autopilot", 191, 191)
    ru_link = open_link(f"udpin:127.0.0.1:{p_ru}", "rUAV", 191, 191)
    veh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rus = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vmav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    rmav = {s: mavlink.MAVLink(None, srcSystem=s, srcComponent=1) for s in m.deployment.ruav_system_ids}
    offboard = ap.guided_mode(ap.PX4)
    hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                           mavlink.MAV_MODE_FLAG_SAFETY_ARMED | 1, offboard.custom_mode, 4, 3)
    rng = np.random.default_rng(np.random.SeedSequence(5))
    with tempfile.TemporaryDirectory(prefix="tuav-bench-companion-") as tmp:
        log = FlightLog(Path(tmp) / "log")
        c = Controller(m, policy, ap_link, ru_link, log, Options())
        t_ms = 10_000

        def send_vehicle(t):
            pos = mavlink.MAVLink_local_position_ned_message(t, 15, 15, -11, 0, 0, 0)
            veh.sendto(pos.pack(vmav), ("127.0.0.1", p_ap))
            veh.sendto(hb.pack(vmav), ("127.0.0.1", p_ap))

        send_vehicle(t_ms)
        send_vehicle(t_ms)
        t_end = time.monotonic() + 5
        while (c.pilot.v.sysid is None or not c.clock.valid or c.pilot.v.hb_v is None) and time.monotonic() < t_end:
            c.spin()
        for r in c.ruavs.ruavs:
            r.battery_wh = 90.0
            r.last_report_v = t_ms / 1000.0
        c.pilot.control.go(State.PREPARE)  # in control over cell 4, the episode starting now
        c.begin_at(4)
        c.pilot.confirm_control(4)
        c.start_episode(t_ms)
        c.start_mission()
        for k in range(DECISIONS):
            t_ms = 10_000 + int(k * m.step_s * 1000)
            send_vehicle(t_ms)
            t_w = time.monotonic() + 0.05
            while (c.clock.last_vehicle_s or 0.0) < t_ms / 1000 and time.monotonic() < t_w:
                c.spin(0.001)
            for mav in rmav.values():
                wh = float(rng.uniform(21.0, 100.0))  # any level, so the look-ups vary
                msg = mavlink.MAVLink_battery_status_message(**battery_status_fields(wh, 100.0, 50.0, False))
                rus.sendto(msg.pack(mav), ("127.0.0.1", p_ru))
            before = c.decisions
            t_w = time.monotonic() + 1.0
            while c.decisions == before and time.monotonic() < t_w:
                c.spin(0.001)
        lat = np.array(c.latencies_us)
        log.close()
    for x in (ap_link, ru_link):
        x.close()
    veh.close()
    rus.close()
    decide_us = min(timeit.repeat(lambda: c.table.decide(4, [3, 2, 1]), number=2000, repeat=5)) / 2000 * 1e6
    return {
        "what": "last battery report parsed -> setpoint written to the UDP socket, in-process, loopback",
        "decisions": int(lat.size),
        "decision_latency_us_p50": round(float(np.percentile(lat, 50)), 1),
        "decision_latency_us_p99": round(float(np.percentile(lat, 99)), 1),
        "decision_latency_us_max": round(float(lat.max()), 1),
        "goal_p99_us": 1000.0,
        "decide_table_lookup_us": round(decide_us, 2),
        # the tail is the OS scheduler's: read it with the machine's load (2 cores here)
        "load_average_1min": round(os.getloadavg()[0], 2),
    }


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
