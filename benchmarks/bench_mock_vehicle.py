"""Mock vehicle at high speed-up: does vehicle time keep pace with speedup x wall time, and what
does it cost in CPU (the demo runs three processes on two cores)?

For each speed-up: the mock runs as a process with one udpout link; a pymavlink client reads
everything and streams position setpoints at 10 Hz of vehicle time in OFFBOARD-like fashion
(PX4 flavour, armed and flying); we measure the achieved vehicle/wall ratio from
LOCAL_POSITION_NED time_boot_ms, messages received per wall second, and the mock's CPU share
from /proc (utime + stime).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from companion.mavlink import mavlink, mavutil
from sim.standins.netutil import free_udp_port

REPO = Path(__file__).resolve().parents[1]
MEASURE_WALL_S = 4.0
MASK = 0b110111111000


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _one(speedup: float) -> dict:
    port = free_udp_port()
    p = subprocess.Popen([sys.executable, "-m", "sim.cli", "mock-vehicle", "--link", f"udpout:127.0.0.1:{port}",
                          "--speedup", str(speedup)], cwd=REPO, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, start_new_session=True)
    c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=245, source_component=190)
    try:
        c.wait_heartbeat(timeout=10)
        c.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        c.mav.command_long_send(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 5.0)
        first = last = None
        n_msgs = 0
        period_wall = 0.1 / speedup  # 10 Hz of vehicle time
        next_sp = time.monotonic()
        cpu0, w0 = _cpu_s(p.pid), time.monotonic()
        while time.monotonic() - w0 < MEASURE_WALL_S:
            now = time.monotonic()
            if now >= next_sp:
                c.mav.set_position_target_local_ned_send(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, MASK, 5, 5, -5,
                                                         0, 0, 0, 0, 0, 0, 0, 0)
                next_sp += period_wall
            m = c.recv_match(blocking=True, timeout=max(0.0005, min(0.01, next_sp - time.monotonic())))
            if m is None:
                continue
            n_msgs += 1
            if m.get_type() == "LOCAL_POSITION_NED":
                if first is None:
                    first = (m.time_boot_ms, time.monotonic())
                last = (m.time_boot_ms, time.monotonic())
        wall = time.monotonic() - w0
        cpu = _cpu_s(p.pid) - cpu0
    finally:
        c.close()
        os.killpg(p.pid, signal.SIGTERM)
        p.wait(10)
    ratio = (last[0] - first[0]) / 1000.0 / (last[1] - first[1])
    return {"speedup": speedup, "achieved_speedup": round(ratio, 2), "mock_cpu_pct": round(100 * cpu / wall, 1),
            "messages_per_wall_s": round(n_msgs / wall)}


def run() -> dict:
    rows = [_one(s) for s in (1.0, 20.0, 50.0, 100.0)]
    return {"runs": rows, "note": "mock_cpu_pct is of one core; client streams 10 Hz vehicle-time setpoints"}


if __name__ == "__main__":
    import json
    print(json.dumps(run(), indent=2))
