"""Fault injection: the SPEC parser, the seeded link-fault layer, and faults seen over the wire."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from mock_vehicle_support import Client, mock_in_thread, mock_process

from companion.core.errors import UserError
from companion.mavlink import mavlink
from sim.standins.faults import REORDER_HOLD_S, FaultSpec, parse_faults
from sim.standins.mock_vehicle.events import NullLog
from sim.standins.mock_vehicle.link_faults import LinkFaults
from sim.standins.netutil import free_udp_port


# ------------------------------------------------------------------ parser
def test_parse_full_spec():
    f = parse_faults("loss=0.1,latency_ms=50,dup=0.01,reorder=0.01,garbage=0.01,blackout=600:3,override=1200,"
                     "nak=arm,refuse_mode=offboard")
    assert (f.loss, f.latency_ms, f.dup, f.reorder, f.garbage) == (0.1, 50.0, 0.01, 0.01, 0.01)
    assert f.blackouts == ((600.0, 3.0),) and f.overrides == (1200.0,)
    assert f.nak_commands == (mavlink.MAV_CMD_COMPONENT_ARM_DISARM,) and f.refuse_modes == ("OFFBOARD",)
    assert f.in_blackout(601.0) and not f.in_blackout(603.0) and f.link_faults


def test_parse_repeats_names_and_empty():
    f = parse_faults("blackout=10:1+20:2, nak=takeoff, nak=MAV_CMD_NAV_LAND, nak=nav_return_to_launch, nak=176,"
                     "override=5+3")
    assert f.blackouts == ((10.0, 1.0), (20.0, 2.0)) and f.overrides == (3.0, 5.0)
    assert f.nak_commands == (mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND,
                              mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_DO_SET_MODE)
    assert parse_faults("") == FaultSpec() == parse_faults(None) == parse_faults("none")
    assert not parse_faults("").any
    assert parse_faults("override=3").any and not parse_faults("override=3").link_faults


@pytest.mark.parametrize("spec,item", [
    ("loss=1.1", "loss=1.1"), ("loss=-0.1", "loss=-0.1"), ("dup=x", "dup=x"), ("latency_ms=-5", "latency_ms=-5"),
    ("blackout=5", "blackout=5"), ("blackout=5:0", "blackout=5:0"), ("blackout=a:1", "blackout=a:1"),
    ("override=-1", "override=-1"), ("nak=fly", "nak=fly"), ("jitter=3", "jitter=3"), ("loss", "loss"),
    ("loss=0.1,loss=0.2", "loss=0.2"), ("refuse_mode=off board", "refuse_mode=off board"), ("loss=nan", "loss=nan"),
])
def test_parse_errors_name_the_item(spec, item):
    with pytest.raises(UserError) as e:
        parse_faults(spec)
    assert repr(item) in str(e.value) and "--faults" in str(e.value)


# ------------------------------------------------------------------ link-fault layer (deterministic)
def _layer(spec: str, seed: int = 1) -> LinkFaults:
    return LinkFaults(parse_faults(spec), np.random.default_rng(np.random.SeedSequence(seed)), NullLog())


def test_loss_dup_garbage_fractions_and_seeded_reproducibility():
    n = 20000
    a = _layer("loss=0.1,dup=0.05,garbage=0.02")
    out = [a.outgoing(0, b"\xfdFRAME", t * 0.001) for t in range(n)]
    delivered = sum(len(x) for x in out)
    assert 0.09 < a.counters.dropped_out / n < 0.11
    assert 0.04 < a.counters.duplicated / (n - a.counters.dropped_out) < 0.06
    assert 0.015 < a.counters.garbage_frames / n < 0.025
    assert delivered == n - a.counters.dropped_out + a.counters.duplicated
    garbled = [f for x in out for f in x if f != b"\xfdFRAME"]
    assert garbled and all(f.endswith(b"\xfdFRAME") and 1 <= len(f) - 6 <= 32 for f in garbled)
    b = _layer("loss=0.1,dup=0.05,garbage=0.02")
    assert [b.outgoing(0, b"\xfdFRAME", t * 0.001) for t in range(n)] == out  # same seed, same faults
    c = _layer("loss=0.1,dup=0.05,garbage=0.02", seed=2)
    assert [c.outgoing(0, b"\xfdFRAME", t * 0.001) for t in range(n)] != out


def test_latency_and_reorder_hold_frames_in_vehicle_time():
    f = _layer("latency_ms=50")
    assert f.outgoing(0, b"a", 1.0) == []
    assert f.due(1.049) == [] and [h.item for h in f.due(1.0501)] == [b"a"]
    r = _layer("reorder=1.0")  # every frame held back by REORDER_HOLD_S
    assert r.incoming(0, "m1", 2.0) == []
    assert [h.item for h in r.due(2.0 + REORDER_HOLD_S + 1e-9)] == ["m1"]


def test_blackout_drops_both_ways_including_held_frames():
    f = _layer("blackout=10:2,latency_ms=100")
    assert f.outgoing(0, b"x", 9.95) == []  # held until 10.05: inside the blackout
    assert f.due(10.1) == [] and f.counters.blackout_out == 1
    assert f.incoming(0, "m", 11.0) == [] and f.counters.blackout_in == 1
    assert f.outgoing(0, b"y", 12.0) == [] and [h.item for h in f.due(12.2)] == [b"y"]


# ------------------------------------------------------------------ over the wire
def test_blackout_silences_the_vehicle_and_logs_events():
    faults = parse_faults("blackout=2:3")
    with mock_in_thread("px4", speedup=10.0, faults=faults) as (srv, url):
        c = Client(url)
        try:
            times = []
            deadline = time.monotonic() + 1.2  # 12 vehicle seconds
            while time.monotonic() < deadline:
                m = c.wait("HEARTBEAT", 0.3)
                if m is not None:
                    times.append(srv.vehicle_time_s())
        finally:
            c.close()
    assert times and min(times) < 2.0 and max(times) > 5.0
    assert not [t for t in times if 2.2 < t < 4.9]  # nothing heard inside the window
    kinds = [r["event"] for r in srv.events.records]
    assert "fault_blackout_start" in kinds and "fault_blackout_end" in kinds
    start = srv.events.of_kind("fault_blackout_start")[0]["t"]
    assert 2.0 <= start < 2.1


def test_override_switches_mode_at_the_given_vehicle_time():
    with mock_in_thread("ardupilot", speedup=10.0, faults=parse_faults("override=3")) as (srv, url):
        c = Client(url)
        try:
            assert c.wait_heartbeat() is not None
            assert c.set_mode("GUIDED").result == mavlink.MAV_RESULT_ACCEPTED
            hb = c.wait("HEARTBEAT", 2.0, lambda m: m.custom_mode == 5)  # LOITER
            assert hb is not None and c.mode() == "LOITER"
        finally:
            c.close()
    ev = srv.events.of_kind("fault_override")
    assert len(ev) == 1 and 3.0 <= ev[0]["t"] < 3.05 and ev[0]["previous"] == "GUIDED"


def test_nak_and_refuse_mode_over_the_wire():
    with mock_in_thread("px4", speedup=5.0, faults=parse_faults("nak=arm,refuse_mode=offboard")) as (srv, url):
        c = Client(url)
        try:
            c.wait_heartbeat()
            assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout_s=1.0) is None
            assert not srv.vehicle.armed
            c.stream_setpoints((0, 0, -3), wall_s=0.5)
            c.setpoint(0, 0, -3)
            assert c.set_mode("OFFBOARD").result == mavlink.MAV_RESULT_DENIED  # stream ok, but refused
            # still ACKed (disarmed: PX4 accepts a takeoff and selects Takeoff, nothing moves)
            assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF).result == mavlink.MAV_RESULT_ACCEPTED
            assert not srv.vehicle.armed
        finally:
            c.close()
    assert srv.vehicle.counters["naks_withheld"] == 1
    assert srv.events.of_kind("fault_refuse_mode")


def test_loss_and_latency_still_fly_and_are_counted():
    spec = parse_faults("loss=0.1,latency_ms=50,dup=0.01,reorder=0.01,garbage=0.01")
    with mock_in_thread("ardupilot", speedup=5.0, faults=spec, seed=7) as (srv, url):
        c = Client(url)
        try:
            assert c.wait_heartbeat() is not None
            ack = None
            for _ in range(5):  # a lossy link: retry like a companion does
                ack = c.set_mode("GUIDED", timeout_s=0.5)
                if ack is not None:
                    break
            assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
            n = 0
            deadline = time.monotonic() + 2.0
            while time.monotonic() < deadline:
                if c.conn.recv_match(blocking=True, timeout=0.1) is not None:
                    n += 1
        finally:
            c.close()
    fc = srv.faults.counters
    assert n > 100 and fc.dropped_out > 0 and fc.delayed > 0 and fc.garbage_frames >= 0
    sent = srv.counters["messages_out"]
    assert 0.05 < fc.dropped_out / sent < 0.16


def test_cli_events_file_has_fault_events_with_vehicle_times(tmp_path):
    port = free_udp_port()
    events = tmp_path / "ev.jsonl"
    with mock_process("--link", f"udpout:127.0.0.1:{port}", "--speedup", "20", "--faults",
                      "blackout=1:1,override=3", "--events", str(events), "--max-vehicle-s", "5") as p:
        assert p.wait(20) == 0
    recs = [json.loads(line) for line in events.read_text().splitlines()]
    by = {r["event"]: r for r in recs}
    assert by["start"]["faults"]["blackouts"] == [[1.0, 1.0]]
    assert 1.0 <= by["fault_blackout_start"]["t"] < 1.1 and 2.0 <= by["fault_blackout_end"]["t"] < 2.1
    assert 3.0 <= by["fault_override"]["t"] < 3.1
    assert by["stop"]["faults"]["blackout_out"] > 0
