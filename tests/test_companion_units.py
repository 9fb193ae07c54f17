"""Companion pieces in isolation: signing key, geofence, vehicle clock, decision table, rUAV
tracking, flavour mode numbers, flight-log directory rules, hostile bytes on a link."""

from __future__ import annotations

import hashlib
import socket
import time

import numpy as np
import pytest
from polling import wait_until

from companion import autopilot as ap
from companion.clock import VehicleClock
from companion.core import grid
from companion.core.errors import UserError
from companion.core.mission import load_mission
from companion.decision import DecisionTable
from companion.flight_log import FlightLog, check_log_dir
from companion.geofence import Geofence
from companion.link import Link, check_url, open_link, split_device
from companion.mavlink import mavlink, mavutil
from companion.ruav_state import RuavTracker
from companion.ruav_telemetry import battery_status_fields
from companion.signing import ENV_VAR, derive_secret, enable_signing, load_signing_key, signing_counts

MISSION = "mission_configs/scenario-1.yaml"


@pytest.fixture(scope="module")
def mission():
    return load_mission(MISSION)


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


# ------------------------------------------------------------------ signing


def test_signing_key_from_file_is_sha256_of_stripped_bytes(tmp_path):
    f = tmp_path / "key"
    f.write_bytes(b"  correct horse battery staple\n")
    assert load_signing_key(f, env={}) == hashlib.sha256(b"correct horse battery staple").digest()
    assert len(derive_secret(b"x")) == 32


def test_signing_key_env_and_off(tmp_path):
    assert load_signing_key(None, env={}) is None
    assert load_signing_key(None, env={ENV_VAR: "abc\n"}) == hashlib.sha256(b"abc").digest()
    # the file wins over the environment
    f = tmp_path / "k"
    f.write_text("file")
    assert load_signing_key(f, env={ENV_VAR: "env"}) == hashlib.sha256(b"file").digest()


def test_signing_key_errors_never_show_the_key(tmp_path):
    with pytest.raises(UserError, match="not found"):
        load_signing_key(tmp_path / "missing", env={})
    empty = tmp_path / "empty"
    empty.write_text("  \n")
    with pytest.raises(UserError, match="empty"):
        load_signing_key(empty, env={})
    with pytest.raises(UserError, match="empty") as e:
        load_signing_key(None, env={ENV_VAR: "   "})
    assert ENV_VAR in str(e.value)


def test_signed_link_drops_unsigned_and_wrongly_signed():
    port = free_udp_port()
    rx = open_link(f"udpin:127.0.0.1:{port}", "test", 1, 1, secret=derive_secret(b"k"))
    good = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=2)
    plain = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=3)
    wrong = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=4)
    try:
        enable_signing(good, derive_secret(b"k"))
        enable_signing(wrong, derive_secret(b"other"))
        for c in (good, plain, wrong):
            c.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0)
        got = []

        def all_three_handled() -> bool:
            got.extend(m.get_srcSystem() for m in rx.poll())
            return rx.counters.bad_frames + len(got) >= 3

        wait_until(all_three_handled, 2.0, "the three HEARTBEATs to be taken or refused")
        assert got == [2]
        counts = signing_counts(rx.conn)
        assert counts["rejected"] == 2 and counts["unsigned_rejected"] == 1 and counts["bad_signature"] == 1
    finally:
        for c in (rx, good, plain, wrong):
            c.close()


# ------------------------------------------------------------------ links and hostile bytes


def test_url_forms():
    assert split_device("/dev/ttyACM0,57600", None) == ("/dev/ttyACM0", 57600)
    assert split_device("/dev/ttyUSB0", 921600) == ("/dev/ttyUSB0", 921600)
    assert split_device("udpin:0.0.0.0:14540", None)[0] == "udpin:0.0.0.0:14540"
    check_url("tcp:127.0.0.1:5760")
    for bad in ("udpin:14540", "tcp:127.0.0.1:", "udpout:host:99999", "udpin:h:port"):
        with pytest.raises(UserError, match="HOST:PORT"):
            check_url(bad)
    with pytest.raises(UserError, match="baud"):
        split_device("/dev/ttyACM0,fast", None)


class _BytesConn:
    """A pymavlink connection fed from a byte string, in chunks (as UDP/serial deliver them)."""

    def __init__(self, data: bytes, chunk: int = 263):
        self.mav = mavlink.MAVLink(None)
        self.mav.robust_parsing = True
        self.chunks = [data[i:i + chunk] for i in range(0, len(data), chunk)]

    def recv_msg(self):
        while True:
            m = self.mav.parse_char(self.chunks.pop(0) if self.chunks else b"")
            if m is not None or not self.chunks:
                return m


def _frame(msg, sysid=1) -> bytes:
    return msg.pack(mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1))


def test_100k_random_bytes_and_truncated_frames_do_not_crash_or_hang():
    rng = np.random.default_rng(np.random.SeedSequence(1234))
    junk = rng.integers(0, 256, 100_000, dtype=np.uint8).tobytes()
    hb = _frame(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3))
    batt = _frame(mavlink.MAVLink_battery_status_message(**battery_status_fields(55.0, 100.0, 50.0, False)), 11)
    # junk, truncated frames (a bad frame swallows up to ~280 bytes of what follows), then valid ones
    data = junk + hb[:7] + batt[:20] + hb + batt[: len(batt) // 2] + hb * 40 + batt
    link = Link(_BytesConn(data), "test", "bytes")
    t0 = time.monotonic()
    msgs = []
    empty_polls = 0
    for _ in range(100_000):
        got = link.poll(500)
        msgs += got
        empty_polls = empty_polls + 1 if not got and not link.conn.chunks else 0
        if empty_polls >= 3:
            break
    assert time.monotonic() - t0 < 60  # bounded (no hang); not a speed assert
    assert link.counters.bad_frames > 100
    kinds = [m.get_type() for m in msgs]
    # the valid frames after the junk still come through (the truncated ones do not)
    assert kinds.count("HEARTBEAT") >= 20 and kinds[-1] == "BATTERY_STATUS"
    assert not any(k.startswith("UNKNOWN") for k in kinds)  # unknown ids from junk are dropped, counted
    assert link.counters.unknown_frames > 0


# ------------------------------------------------------------------ geofence


def test_geofence_clamps_and_reports(mission):
    f = Geofence.for_mission(mission)
    assert (f.north_min_m, f.north_max_m, f.east_min_m, f.east_max_m) == (-2.0, 32.0, -2.0, 32.0)
    inside = grid.cell_setpoint_ned(mission, 4)
    assert f.contains(*inside) and f.clamp(*inside) == (inside, False)
    (x, y, z), moved = f.clamp(100.0, -50.0, -80.0)
    assert moved and (x, y, z) == (32.0, -2.0, -50.0)
    (x, y, z), moved = f.clamp(float("nan"), 5.0, -1.0)  # below the altitude floor
    assert moved and x == 15.0 and z == -2.0
    assert all(f.contains(*f.clamp(a, b, c)[0]) for a, b, c in [(1e9, -1e9, 1e9), (-1e9, 1e9, -1e9)])


# ------------------------------------------------------------------ clock


def test_vehicle_clock_is_the_newest_timestamp_ignores_reordering_and_resets_on_reboot():
    c = VehicleClock(wall=lambda: 100.0)
    assert not c.valid and c.now() == 0.0 and c.silent_wall_s(100.0) == 0.0
    assert c.update_ms(30_000, wall_s=100.0)
    assert c.now() == 30.0  # nothing extrapolated: no timestamp, no vehicle time
    assert c.silent_wall_s(100.5) == pytest.approx(0.5)  # the autopilot silent for 0.5 wall s
    assert c.update_ms(30_000, wall_s=100.6) and c.silent_wall_s(100.6) == pytest.approx(0.6)  # same instant
    assert not c.update_ms(29_990, wall_s=100.6)  # reordered: ignored
    assert c.last_vehicle_s == 30.0
    assert c.update_ms(500, wall_s=101.0)  # far older: a reboot
    assert c.reboots == 1 and c.last_vehicle_s == 0.5


def test_vehicle_clock_reports_its_pace():
    c = VehicleClock()
    assert c.rate() is None
    for i in range(400):  # 50 vehicle ms every 2.5 wall ms = 20x
        c.update_ms(50 * i, wall_s=0.0025 * i)
    assert c.rate() == pytest.approx(20.0, rel=1e-6)


# ------------------------------------------------------------------ decision table


def test_decision_table_agrees_with_the_shared_rules(mission):
    rng = np.random.default_rng(np.random.SeedSequence(7))
    q = rng.normal(size=(mission.n_states, grid.N_ACTIONS))
    q[::7] = 0.0  # ties: hover must win where available
    t = DecisionTable(mission, q)
    g = mission.grid
    nxt = grid.transition_table(g.rows, g.cols)
    for s in range(mission.n_states):
        cell, levels = grid.decode_state(s, mission.n_ruavs, mission.battery.levels)
        d = t.decide(cell, levels)
        a = grid.greedy_action(q[s], nxt[cell] >= 0)
        assert d.state == s and d.action == a and d.target_cell == nxt[cell, a] >= 0
        assert d.setpoint_ned == grid.cell_setpoint_ned(mission, d.target_cell)
    assert t.clamped_cells == []
    with pytest.raises(ValueError):
        DecisionTable(mission, q[:-1])


def test_levels(mission):
    t = DecisionTable(mission, np.zeros((mission.n_states, 9)))
    assert [t.level(b, True) for b in (100.0, 79.99, 60.0, 20.0)] == [4, 3, 3, 1]
    assert t.level(90.0, False) == 0 and t.level(None, True) == 0


# ------------------------------------------------------------------ rUAV tracking


def _batt(wh, gone=False, **override):
    fields = battery_status_fields(wh, 100.0, 50.0, gone) | override
    return mavlink.MAVLink_battery_status_message(**fields)


def test_ruav_tracker_rules(mission):
    tr = RuavTracker((11, 12), 100.0, 20.0, timeout_s=5.0)
    r, ev = tr.battery_status(11, _batt(70.0), now_v=1.0, wall=0.0)
    assert ev is None and r.battery_wh == pytest.approx(70.0, abs=0.03) and tr.live(r)
    # impossible reports are ignored and counted
    for bad in (_batt(50.0, energy_consumed=-5), _batt(50.0, battery_remaining=150),
                _batt(50.0, energy_consumed=100 * 36 + 50), _batt(50.0, energy_consumed=float("nan"))):
        _, ev = tr.battery_status(11, bad, now_v=2.0, wall=0.0)
        assert ev == "ruav_invalid_battery"
    assert tr.ruavs[0].invalid_reports == 4 and tr.ruavs[0].battery_wh == pytest.approx(70.0, abs=0.03)
    assert tr.battery_status(99, _batt(50.0), 2.0, 0.0) == (None, None)  # unknown system id
    # silence -> stale (level 0), then back
    tr.battery_status(12, _batt(60.0), now_v=1.0, wall=0.0)
    assert [r.sysid for r in tr.check_stale(6.5)] == [11, 12]
    assert not tr.live(tr.ruavs[0]) and tr.all_left()
    # ... but the mission ends on silence only after 3 timeouts
    assert not tr.all_left(15.9, end_factor=3.0) and tr.all_left(16.5, end_factor=3.0)
    _, ev = tr.battery_status(11, _batt(69.0), now_v=7.0, wall=0.0)
    assert ev == "ruav_telemetry_restored" and tr.live(tr.ruavs[0])
    # below the reserve, or EMERGENCY: gone for good
    _, ev = tr.battery_status(11, _batt(19.9), now_v=8.0, wall=0.0)
    assert ev == "ruav_left" and tr.ruavs[0].gone
    _, ev = tr.battery_status(12, _batt(45.0, gone=True), now_v=8.0, wall=0.0)
    assert ev == "ruav_telemetry_restored" or ev == "ruav_left"
    assert tr.ruavs[1].gone and tr.all_left()
    assert tr.left_time(11, float("nan")) is None and tr.left_time(11, 123.4).left_s == 123.4


# ------------------------------------------------------------------ flavours


def _hb(autopilot, custom_mode, armed=False, mtype=mavlink.MAV_TYPE_QUADROTOR):
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return mavlink.MAVLink_heartbeat_message(mtype, autopilot, base, custom_mode, 4, 3)


def test_flavour_detection_and_mode_numbers_match_pymavlink():
    px4 = _hb(mavlink.MAV_AUTOPILOT_PX4, ap.guided_mode(ap.PX4).custom_mode, armed=True)
    apm = _hb(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, ap.guided_mode(ap.ARDUPILOT).custom_mode)
    assert ap.flavour_of(px4) == ap.PX4 and ap.flavour_of(apm) == ap.ARDUPILOT
    assert ap.is_armed(px4) and not ap.is_armed(apm)
    assert ap.flavour_of(_hb(mavlink.MAV_AUTOPILOT_GENERIC, 0)) is None
    assert ap.flavour_of(_hb(mavlink.MAV_AUTOPILOT_PX4, 0, mtype=mavlink.MAV_TYPE_GCS)) is None
    assert mavutil.mode_string_v10(px4) == "OFFBOARD"
    assert mavutil.mode_string_v10(apm) == "GUIDED"
    assert mavutil.mode_string_v10(_hb(mavlink.MAV_AUTOPILOT_PX4, ap.land_mode(ap.PX4).custom_mode)) == "LAND"
    apm_land = _hb(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, ap.land_mode(ap.ARDUPILOT).custom_mode)
    assert mavutil.mode_string_v10(apm_land) == "LAND"
    assert ap.in_mode(ap.PX4, 6 << 16, ap.guided_mode(ap.PX4))
    assert not ap.in_mode(ap.PX4, 3 << 16, ap.guided_mode(ap.PX4))
    assert ap.mode_name(ap.PX4, (4 << 16) | (3 << 24)) == "AUTO.LOITER"
    assert np.isnan(ap.takeoff_altitude_param(ap.PX4, 11.0)) and ap.takeoff_altitude_param(ap.ARDUPILOT, 11.0) == 11.0


# ------------------------------------------------------------------ flight log


def test_log_dir_never_overwritten(tmp_path):
    d = tmp_path / "log"
    assert check_log_dir(d) == d  # new: fine
    log = FlightLog(d)
    log.event("x", 1.0, a=float("nan"))
    log.close()
    with pytest.raises(UserError, match="not empty"):
        check_log_dir(d)
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(UserError, match="not a directory"):
        check_log_dir(f)
    assert (d / "flight_log.jsonl").read_text().count("null") == 1  # NaN written as strict-JSON null


def test_unused_telemetry_is_not_decoded_but_logged(tmp_path):
    from companion.link import TlogWriter
    port = free_udp_port()
    tlog = TlogWriter(tmp_path / "t.tlog")
    rx = open_link(f"udpin:127.0.0.1:{port}", "test", 191, 191, tlog=tlog)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        att = _frame(mavlink.MAVLink_attitude_message(1000, 0.1, 0.2, 0.3, 0, 0, 0))
        hb = _frame(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3))
        for f in (att, hb, att + hb):  # the last: two frames in one datagram (a lockstep tick's)
            s.sendto(f, ("127.0.0.1", port))
        got = []
        wait_until(lambda: got.extend(m.get_type() for m in rx.poll()) or len(got) >= 2, 2.0,
                   "both HEARTBEATs to be decoded")
    finally:
        s.close()
        rx.close()
        tlog.close()
    assert got == ["HEARTBEAT", "HEARTBEAT"] and rx.counters.skipped == 2  # ATTITUDE never decoded
    logged = [m.get_type() for m in iter(mavutil.mavlink_connection(str(tmp_path / "t.tlog")).recv_match, None)]
    assert logged == ["ATTITUDE", "HEARTBEAT", "ATTITUDE", "HEARTBEAT"]
