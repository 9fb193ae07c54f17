"""``tuav companion`` refuses bad input before touching a link: exit 2, a clear message, and an
existing flight log left intact."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.core.mission import load_mission
from companion.core.policy_file import save_policy

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "mission_configs/scenario-1.yaml"
POLICY = ROOT / "policies/paper-protocol/scenario-1.npz"


def run_companion(*args, env=None, timeout=60):
    cmd = [sys.executable, "-m", "sim.cli", "companion", *map(str, args)]
    return subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=timeout, cwd=ROOT,
                          env={**os.environ, **(env or {})})


@pytest.fixture
def old_log(tmp_path):
    d = tmp_path / "old-log"
    d.mkdir()
    (d / "flight_log.jsonl").write_text('{"type": "decision", "k": 0}\n')
    (d / "summary.json").write_text("{}\n")
    return d


def _snapshot(d: Path):
    return {p.name: p.read_bytes() for p in d.iterdir()}


def _base(tmp_path, **over):
    a = {"--policy": POLICY, "--mission": MISSION, "--autopilot": "udpin:127.0.0.1:9",
         "--log": tmp_path / "new-log", "--connect-timeout": 1}
    a.update(over)
    return [x for k, v in a.items() if v is not None for x in (k, v)]


def test_policy_for_another_mission_is_refused(tmp_path, old_log):
    before = _snapshot(old_log)
    other = ROOT / "policies/paper-protocol/scenario-2.npz"
    r = run_companion(*_base(tmp_path, **{"--policy": other, "--log": old_log}))
    assert r.returncode == 2, r.stderr
    assert "trained for another mission" in r.stderr and "Traceback" not in r.stderr
    assert _snapshot(old_log) == before


@pytest.mark.parametrize("damage", ["truncate", "garbage", "checksum"])
def test_corrupt_policy_is_refused(tmp_path, damage):
    bad = tmp_path / "bad.npz"
    if damage == "truncate":
        bad.write_bytes(POLICY.read_bytes()[:300])
    elif damage == "garbage":
        bad.write_bytes(os.urandom(2000))
    else:
        m = load_mission(MISSION)
        save_policy(bad, np.zeros((m.n_states, 9)), m, {"protocol": "test"})
        with np.load(bad) as z:
            q, meta = z["q"].copy(), z["meta"].copy()
        q[5, 3] = 1.0  # a Q-value altered after the checksum was recorded
        with open(bad, "wb") as f:
            np.savez(f, q=q, meta=meta)
    r = run_companion(*_base(tmp_path, **{"--policy": bad}))
    assert r.returncode == 2, r.stderr
    assert str(bad) in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "new-log").exists()  # refused before anything was created


MISSION_ERRORS = [
    ("grid:\n  rows: 3", "grid:\n  rows: three", "grid.rows"),
    ("  rows: 3\n", "  rows: 3\n  colour: red\n", "grid.colour"),
    ("  ruav_system_ids: [11, 12, 13]", "  ruav_system_ids: [11, 11, 13]", "deployment.ruav_system_ids"),
    ("  ruav_system_ids: [11, 12, 13]", "  ruav_system_ids: [11, 12]", "deployment.ruav_system_ids"),
    ("  start_cell: null", "  start_cell: [5, 5]", "deployment.start_cell"),
    ("  on_end: land", "  on_end: crash", "deployment.on_end"),
    ("  altitude_max_m: 50.0", "  altitude_max_m: 5.0", "altitude"),
    ("  heartbeat_timeout_s: 1.5", "  heartbeat_timeout_s: -1", "failsafe.heartbeat_timeout_s"),
    ("  pt_w: 35.0", "  pt_w: 1.0e+6", "radio.pt_w"),
    ("name: scenario-1", "name: [scenario-1", "not valid YAML"),
]


@pytest.mark.parametrize("old,new,expect", MISSION_ERRORS, ids=[e[2] for e in MISSION_ERRORS])
def test_bad_mission_config_is_refused(tmp_path, old_log, old, new, expect):
    text = MISSION.read_text()
    assert old in text
    bad = tmp_path / "mission.yaml"
    bad.write_text(text.replace(old, new, 1))
    before = _snapshot(old_log)
    r = run_companion(*_base(tmp_path, **{"--mission": bad, "--log": old_log}))
    assert r.returncode == 2, r.stderr
    assert expect in r.stderr and str(bad) in r.stderr and "Traceback" not in r.stderr
    assert _snapshot(old_log) == before


def test_existing_log_is_never_overwritten(tmp_path, old_log):
    before = _snapshot(old_log)
    r = run_companion(*_base(tmp_path, **{"--log": old_log}))
    assert r.returncode == 2 and "refusing to overwrite" in r.stderr
    assert _snapshot(old_log) == before


def test_bad_arguments(tmp_path):
    for over, expect in [({"--sysid": 12}, "rUAVs' ids"), ({"--sysid": 0}, "--sysid"),
                         ({"--setpoint-rate-hz": 5}, "--setpoint-rate-hz"),
                         ({"--autopilot": "udpin:localhost"}, "HOST:PORT"),
                         ({"--signing-key-file": tmp_path / "nokey"}, "signing key file not found")]:
        r = run_companion(*_base(tmp_path, **over))
        assert r.returncode == 2 and expect in r.stderr, (over, r.stderr)


def test_no_autopilot_is_a_clear_error_and_nothing_but_heartbeats_was_sent(tmp_path):
    import socket
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.2)
    port = s.getsockname()[1]
    try:
        r = run_companion(*_base(tmp_path, **{"--autopilot": f"udpout:127.0.0.1:{port}"}))
        got = []
        while True:
            try:
                got.append(s.recv(4096))
            except TimeoutError:
                break
    finally:
        s.close()
    assert r.returncode == 2 and "no PX4/ArduPilot HEARTBEAT" in r.stderr
    # the refusal is said once, in its clear line; the raw event goes only into the flight log
    assert r.stderr.count("no PX4/ArduPilot HEARTBEAT") == 1 and "user_error" not in r.stderr
    events = [json.loads(line) for line in (tmp_path / "new-log" / "flight_log.jsonl").read_text().splitlines()]
    assert any(e.get("event") == "user_error" for e in events)
    from companion.mavlink import mavlink
    mav = mavlink.MAVLink(None)
    kinds = {m.get_type() for d in got for m in (mav.parse_buffer(d) or [])}
    assert kinds == {"HEARTBEAT"}  # only our own heartbeats went out
    assert (tmp_path / "new-log" / "summary.json").exists()


def test_tuav_companion_console_script_help():
    exe = shutil.which("tuav-companion", path=str(Path(sys.executable).parent))
    assert exe is not None
    r = subprocess.run([exe, "--help"], check=False, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "--signing-key-file" in r.stdout and "--ruav-link" in r.stdout


def test_serial_link_form(tmp_path):
    """DEV,BAUD on a pseudo-terminal: our HEARTBEATs go out, the autopilot's is recognised."""
    pytest.importorskip("serial")
    import select
    import time
    import tty

    from companion.mavlink import mavlink
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    cmd = [sys.executable, "-m", "sim.cli", "companion", "--policy", str(POLICY), "--mission", str(MISSION),
           "--autopilot", f"{os.ttyname(slave)},57600", "--log", str(tmp_path / "log"), "--ruav-wait", "1",
           "--connect-timeout", "10"]
    p = subprocess.Popen(cmd, cwd=ROOT, stderr=subprocess.PIPE, text=True, start_new_session=True)
    hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4, 3)
    frame = hb.pack(mavlink.MAVLink(None, srcSystem=1, srcComponent=1))
    got = b""
    try:
        t_end = time.monotonic() + 20
        while time.monotonic() < t_end and p.poll() is None:
            os.write(master, frame)
            if select.select([master], [], [], 0.2)[0]:
                got += os.read(master, 4096)
        _, err = p.communicate(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        os.close(master)
        os.close(slave)
    assert "autopilot: px4" in err and "no BATTERY_STATUS" in err and p.returncode == 2
    sent = mavlink.MAVLink(None).parse_buffer(got) or []
    assert sent and {m.get_type() for m in sent} == {"HEARTBEAT"}
    assert all(m.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER and m.get_srcSystem() == 191 for m in sent)
