"""Hostile input to the mock vehicle: random bytes, malformed and truncated frames, nonsense
values. No crash, no hang; counted and logged; the vehicle still answers afterwards."""

from __future__ import annotations

import socket
import time

import numpy as np
from mock_vehicle_support import Client, mock_in_thread
from polling import wait_until

from companion.mavlink import mavlink
from sim.standins.netutil import free_tcp_port, free_udp_port

SEED = 20261212


def _frame(msg, seq: int = 0, sysid: int = 66) -> bytes:
    enc = mavlink.MAVLink(None, sysid, 1)
    enc.seq = seq
    return bytes(msg.pack(enc))


def _arm_frame() -> bytes:
    return _frame(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0,
                                                       0))


def _handled_up_to_here(send, srv, sysid: int) -> None:
    """Until the mock has handled a HEARTBEAT from ``sysid`` (a system nothing else is), sent after
    the input with ``send``: it reads its link in order, so everything sent before was handled too.
    Sent again on each look (loopback UDP may drop a datagram)."""
    hb = _frame(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3),
                sysid=sysid)

    def seen() -> bool:
        send(hb)
        return (sysid, 1) in srv.peers

    wait_until(seen, 5.0, f"the mock to handle a HEARTBEAT from system {sysid} sent after the input", 0.05)


def _still_answers(c: Client) -> bool:
    """The vehicle answers a fresh REQUEST_MESSAGE (old ACKs still queued from a flood are skipped)."""
    for _ in range(3):
        c.conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                     mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
        if c.wait("AUTOPILOT_VERSION", 1.0) is not None:
            return True
    return False


def _assert_still_serving(port: int) -> None:
    """A fresh client on the flooded UDP port still gets HEARTBEATs and answers."""
    c = Client(f"udpout:127.0.0.1:{port}")
    try:
        c.conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert c.wait_heartbeat(5) is not None
        assert _still_answers(c)
    finally:
        c.close()


def test_100k_random_bytes_over_udp():
    port = free_udp_port()
    rng = np.random.default_rng(np.random.SeedSequence(SEED))
    with mock_in_thread("px4", speedup=5.0, links=[f"udpin:127.0.0.1:{port}"]) as (srv, _url):
        attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sent = 0
            while sent < 100_000:
                n = int(rng.integers(1, 1400))
                attacker.sendto(rng.bytes(n), ("127.0.0.1", port))
                sent += n
                if sent % 20 < 2:
                    time.sleep(0.001)  # paces the sender: the mock's receive buffer drains a little
            _handled_up_to_here(lambda b: attacker.sendto(b, ("127.0.0.1", port)), srv, 77)
        finally:
            attacker.close()
        _assert_still_serving(port)
        assert not srv.vehicle.armed  # random bytes never made a command
    bad = srv.bad_frames
    assert sum(bad.values()) > 100 and bad.get("bad_prefix", 0) > 0
    assert srv.events.of_kind("bad_input")  # logged (first of each kind)
    assert srv.counters["parser_errors"] == 0


def test_malformed_and_truncated_frames_over_udp():
    port = free_udp_port()
    rng = np.random.default_rng(np.random.SeedSequence(SEED + 1))
    good = _arm_frame()
    crc_broken = good[:-1] + bytes([good[-1] ^ 0xFF])
    bad_flags = good[:2] + b"\x7e" + good[3:]  # unknown incompat flags (not the signed bit)
    long_len = good[:1] + b"\xff" + good[2:]  # length says 255, far more than there is
    v1 = bytes(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mavlink.MAVLink(None, 66, 1),
                                                                           force_mavlink1=True))
    unknown_id = b"\xfd\x01\x00\x00\x00\x42\x01\xff\xff\xff\x00\x12\x34"  # msgid 0xffffff
    with mock_in_thread("px4", speedup=5.0, links=[f"udpin:127.0.0.1:{port}"]) as (srv, _url):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            for i in range(300):
                cut = int(rng.integers(1, len(good)))
                s.sendto(good[:cut], ("127.0.0.1", port))  # truncated
                s.sendto([crc_broken, bad_flags, long_len, v1, unknown_id][i % 5], ("127.0.0.1", port))
                if i % 50 == 0:
                    time.sleep(0.005)  # paces the sender: the mock's receive buffer drains a little
            _handled_up_to_here(lambda b: s.sendto(b, ("127.0.0.1", port)), srv, 77)
        finally:
            s.close()
        _assert_still_serving(port)
        assert not srv.vehicle.armed  # no broken arm frame got through
    bad = srv.bad_frames
    assert bad.get("truncated_frame", 0) >= 100
    assert bad.get("bad_crc", 0) > 0 and bad.get("bad_flags", 0) > 0
    assert srv.counters["unknown_msgid"] > 0


def test_random_bytes_and_fragments_over_tcp():
    port = free_tcp_port()
    rng = np.random.default_rng(np.random.SeedSequence(SEED + 2))
    with mock_in_thread("ardupilot", speedup=5.0, links=[f"tcpin:127.0.0.1:{port}"]) as (srv, _url):
        s = socket.create_connection(("127.0.0.1", port), timeout=5)
        try:
            s.sendall(rng.bytes(100_000))
            s.sendall(_arm_frame()[:7])  # a fragment, then the connection drops
        finally:
            s.close()
        link = srv.links[0]
        n = 100_000 + 7
        # every byte read, and the dropped connection seen (the port listens again)
        wait_until(lambda: link.bytes_in == n and link.conn.port is None, 5.0,
                   f"the mock to read the {n} bytes and see the client leave")
        c = Client(f"tcp:127.0.0.1:{port}")
        try:
            assert c.wait_heartbeat(5) is not None
            assert _still_answers(c)
        finally:
            c.close()
    assert sum(srv.bad_frames.values()) > 100


def test_well_formed_frames_with_nonsense_values():
    with mock_in_thread("px4", speedup=5.0) as (srv, url):
        c = Client(url)
        try:
            c.wait_heartbeat()
            nan, inf = float("nan"), float("inf")
            m = c.conn.mav
            for cmd in [*list(mavlink.enums["MAV_CMD"])[:400:7], 400, 22, 21, 176, 511, 512, 520, 178]:
                for vals in ((nan,) * 7, (inf,) * 7, (-1e38,) * 7, (1e38,) * 7):
                    m.command_long_send(1, 1, cmd, 0, *vals)
            m.set_mode_send(1, 1, 0xFFFFFFFF)
            m.set_mode_send(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0xFFFFFFFF)
            m.param_set_send(1, 1, b"\xff\xfe\x00NOPE", nan, 99)
            m.param_set_send(1, 1, b"COM_OF_LOSS_T", nan, mavlink.MAV_PARAM_TYPE_REAL32)
            m.param_request_read_send(1, 1, b"", 30000)
            for mask in (0, 0xFFFF, 0b110111111000):
                m.set_position_target_local_ned_send(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, inf, nan, -1e38,
                                                     nan, inf, 1e38, 0, 0, 0, nan, nan)
            m.set_position_target_local_ned_send(0, 1, 1, 99, 0, 1, 2, 3, 0, 0, 0, 0, 0, 0, 0, 0)
            m.timesync_send(0, -5)
            _handled_up_to_here(c.conn.write, srv, 77)
            assert _still_answers(c)
            assert srv.vehicle.params.get("COM_OF_LOSS_T") == 1.0  # NaN refused
            assert not srv.vehicle.armed  # arm with param1 NaN/inf/1e38 is refused
            lp = c.wait("LOCAL_POSITION_NED", 2)
            assert lp is not None and lp.z == 0.0  # still on the ground, nothing moved it
        finally:
            c.close()
    assert srv.vehicle.counters["setpoints_ignored"] >= 3
