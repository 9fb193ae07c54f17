"""Lockstep end to end: the same seed gives the same companion flight log, byte for byte, even with
the two demos and two CPU hogs competing for the cores (``tuav demo``, lockstep by default)."""

from __future__ import annotations

import contextlib
import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from polling import wait_until

from companion import lockstep
from companion.mavlink import mavlink

# The demos of this module run beside the e2e accuracy ones' group, one module at a time.
pytestmark = pytest.mark.xdist_group("e2e-accuracy")

ROOT = Path(__file__).resolve().parents[1]
HOG = "import time\nt = time.monotonic() + 120\nwhile time.monotonic() < t:\n    pass\n"  # bounded


def short_mission(tmp_path: Path) -> Path:
    data = yaml.safe_load((ROOT / "mission_configs" / "scenario-1.yaml").read_text())
    data["battery"]["init_range_wh"] = [22.0, 28.0]  # episodes of 2-10 min: the fingerprint is unchanged
    p = tmp_path / "scenario-1-short.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_same_seed_same_flight_log_byte_for_byte_under_load(tmp_path):
    mission = short_mission(tmp_path)
    hogs = [subprocess.Popen([sys.executable, "-c", HOG]) for _ in range(2)]
    demos = []
    try:
        for run in ("a", "b"):  # side by side: each is the other's load, and the hog is both's
            cmd = [sys.executable, "-m", "sim.cli", "demo", "--json", "--mission", str(mission), "--seed", "1",
                   "--flavour", "ardupilot", "--log-dir", str(tmp_path / run)]
            demos.append(subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True))
        outs = [json.loads(p.communicate(timeout=300)[0].strip().splitlines()[-1]) for p in demos]
    finally:
        for p in demos + hogs:
            if p.poll() is None:
                p.kill()
            p.wait(10)
    for out in outs:
        assert out["e2e"]["completed"] and out["run"]["lockstep"], out["e2e"]["events"]
    logs = [(tmp_path / run / "companion" / "flight_log.jsonl").read_bytes() for run in ("a", "b")]
    decisions = [ln for ln in logs[0].splitlines() if b'"type":"decision"' in ln]
    assert len(decisions) > 5
    assert logs[0] == logs[1]
    # and it flew the policy as the simulation does
    for a, b in zip(outs[0]["e2e"]["flying_time_min"], outs[0]["sim"]["flying_time_min"], strict=True):
        assert abs(a - b) <= 0.25


def test_a_lockstep_vehicle_does_not_move_without_its_peers(tmp_path):
    """The mock in lockstep with a peer that never answers: vehicle time stays at 0 (it would be
    ~2.5 s of vehicle time free-running at 5x over the same 0.5 s)."""
    events = tmp_path / "events.jsonl"
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(0.2)
    cmd = [sys.executable, "-m", "sim.cli", "mock-vehicle", "--link", f"udpout:127.0.0.1:{peer.getsockname()[1]}",
           "--lockstep", "0", "--speedup", "5", "--events", str(events)]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    parser = mavlink.MAVLink(None)
    asked_at: list[float] = []  # wall times the mock asked its peer for the HELLO (again)

    def asked_over_half_a_second() -> bool:
        with contextlib.suppress(TimeoutError):
            for m in parser.parse_buffer(peer.recv(65536)) or []:
                if lockstep.is_request(m) and m.ts1 == lockstep.HELLO_NS:
                    asked_at.append(time.monotonic())
        return len(asked_at) >= 2 and asked_at[-1] - asked_at[0] >= 0.5

    try:
        # still asking 0.5 s after it first asked: the mock ran all along, waiting for an answer
        wait_until(asked_over_half_a_second, 30.0, "the mock to ask its peer for 0.5 s", poll_s=0)
    finally:
        p.terminate()
        p.wait(10)
        peer.close()
    stop = [json.loads(x) for x in events.read_text().splitlines() if '"event":"stop"' in x]
    assert stop and stop[-1]["vehicle_time_s"] == 0.0 and stop[-1]["messages_out"] == 0
