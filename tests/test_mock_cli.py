"""``tuav mock-vehicle`` as a process: bad arguments, clean shutdown, vehicle time vs wall time."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest
from mock_vehicle_support import REPO, Client, mock_process

from sim.standins.netutil import free_udp_port


def _run(*args: str, timeout_s: float = 20.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sim.cli", "mock-vehicle", *args], check=False, cwd=REPO,
                          capture_output=True, text=True, timeout=timeout_s)


@pytest.mark.parametrize("args,needle", [
    (["--link", "udpout:127.0.0.1"], "--link"),
    (["--link", "bogus://x"], "unknown link URL"),
    (["--link", "udpin:127.0.0.1:70000"], "1..65535"),
    (["--speedup", "0"], "--speedup"),
    (["--speedup", "nan"], "--speedup"),
    (["--home-ned", "1;2"], "--home-ned"),
    (["--sysid", "0"], "--sysid"),
    (["--faults", "loss=1.5"], "loss=1.5"),
    (["--faults", "nak=frobnicate"], "nak=frobnicate"),
    (["--mission", "/nonexistent/mission.yaml"], "mission.yaml"),
    (["--signing-key-file", "/nonexistent/key"], "signing key file not found"),
    (["--events", "/nonexistent/dir/ev.jsonl"], "--events"),
])
def test_bad_arguments_exit_2_with_a_message(args, needle):
    r = _run(*args)
    assert r.returncode == 2, r.stderr
    assert needle in r.stderr
    assert "Traceback" not in r.stderr


def test_port_in_use_is_a_user_error():
    port = free_udp_port()
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", port))
        r = _run("--link", f"udpin:127.0.0.1:{port}")
    assert r.returncode == 2 and "cannot open" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_cleanly_with_exit_0(tmp_path, sig):
    port = free_udp_port()
    events = tmp_path / "events.jsonl"
    with mock_process("--link", f"udpout:127.0.0.1:{port}", "--events", str(events)) as p:
        c = Client(f"udpin:127.0.0.1:{port}")
        try:
            assert c.wait_heartbeat(10) is not None
        finally:
            c.close()
        p.send_signal(sig)
        assert p.wait(10) == 0
    recs = [json.loads(line) for line in events.read_text().splitlines()]
    assert recs[0]["event"] == "start" and recs[-1]["event"] == "stop"


def test_vehicle_time_runs_speedup_times_wall_time(tmp_path):
    speedup = 20.0
    port = free_udp_port()
    mission = REPO / "mission_configs" / "scenario-1.yaml"
    with mock_process("--link", f"udpout:127.0.0.1:{port}", "--speedup", str(speedup), "--mission", str(mission),
                      "--home-ned", "5,15"):
        c = Client(f"udpin:127.0.0.1:{port}")
        try:
            assert c.wait_heartbeat(10) is not None
            first = c.wait("LOCAL_POSITION_NED", 5)
            w0 = time.monotonic()
            hb_count = 0
            deadline = w0 + 1.5
            last = first
            while time.monotonic() < deadline:
                m = c.conn.recv_match(blocking=True, timeout=0.1)
                if m is None:
                    continue
                if m.get_type() == "HEARTBEAT":
                    hb_count += 1
                elif m.get_type() == "LOCAL_POSITION_NED":
                    last = m
            wall = time.monotonic() - w0
        finally:
            c.close()
    ratio = (last.time_boot_ms - first.time_boot_ms) / 1000.0 / wall
    assert 0.7 * speedup < ratio < 1.3 * speedup, ratio
    assert 0.6 * speedup * wall < hb_count < 1.4 * speedup * wall  # a 1 Hz heartbeat, in vehicle time
    assert (last.x, last.y, last.z) == (5.0, 15.0, 0.0)  # --home-ned: on the ground there


def test_mission_sets_speed_limits(tmp_path):
    import argparse

    from sim.commands import mock_vehicle as cmd
    p = argparse.ArgumentParser()
    cmd.add_arguments(p)
    mission = tmp_path / "m.yaml"
    text = (REPO / "mission_configs" / "scenario-1.yaml").read_text()
    assert "max_speed_m_s: 12.0" in text
    mission.write_text(text.replace("max_speed_m_s: 12.0", "max_speed_m_s: 3.5"))
    cfg = cmd.build_config(p.parse_args(["--mission", str(mission), "--flavour", "ardupilot"]))
    from sim.standins.mock_vehicle import MockVehicle
    v = MockVehicle(cfg.vehicle)
    assert v.params.get("WPNAV_SPEED") == 350.0 and v.kin.limits.max_speed_xy_m_s == 3.5
    assert cfg.links == ["udpout:127.0.0.1:14540"]
