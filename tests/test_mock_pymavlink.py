"""pymavlink alone against the mock vehicle, over loopback (mock in a thread)."""

from __future__ import annotations

import itertools
import time

from mock_vehicle_support import Client, mock_in_thread, near
from polling import wait_until

from companion.mavlink import mavlink
from sim.standins.netutil import free_tcp_port, free_udp_port

SPEEDUP = 5.0


def test_ardupilot_guided_arm_takeoff_setpoint_reached():
    with mock_in_thread("ardupilot", speedup=SPEEDUP, home_ned_m=(2.0, 3.0)) as (_srv, url):
        c = Client(url)
        try:
            hb = c.wait_heartbeat()
            assert hb is not None and hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
            assert hb.type == mavlink.MAV_TYPE_QUADROTOR
            assert c.mode() == "STABILIZE"
            assert c.set_mode("GUIDED").result == mavlink.MAV_RESULT_ACCEPTED
            assert c.wait("HEARTBEAT", 3, lambda m: m.custom_mode == 4) is not None
            assert c.mode() == "GUIDED"
            assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
            hb = c.wait("HEARTBEAT", 3, lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            assert hb is not None
            assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10).result == mavlink.MAV_RESULT_ACCEPTED
            lp = c.wait("LOCAL_POSITION_NED", 10, lambda m: m.z < -9.8)
            assert lp is not None and abs(lp.x - 2.0) < 0.01 and abs(lp.y - 3.0) < 0.01
            target = (20.0, 10.0, -11.0)
            last = c.stream_setpoints(target, wall_s=8.0, rate_hz=5.0, until=lambda m: near(m, target, 0.1))
            assert near(last, target, 0.1), last
            gp = c.wait("GLOBAL_POSITION_INT", 3)
            assert gp is not None and abs(gp.relative_alt - 11000) < 200
            ext = c.wait("EXTENDED_SYS_STATE", 3)
            assert ext.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
            assert c.command(mavlink.MAV_CMD_NAV_LAND).result == mavlink.MAV_RESULT_ACCEPTED
            assert c.wait("HEARTBEAT", 3, lambda m: m.custom_mode == 9) is not None
        finally:
            c.close()


def test_px4_offboard_rules_over_the_wire():
    with mock_in_thread("px4", speedup=SPEEDUP) as (srv, url):
        c = Client(url)
        try:
            assert c.wait_heartbeat().autopilot == mavlink.MAV_AUTOPILOT_PX4
            assert c.mode() == "LOITER"  # PX4 boots in Hold (AUTO.LOITER)
            assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
            assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"),
                             488.0 + 6.0).result == mavlink.MAV_RESULT_ACCEPTED  # AMSL, as PX4 reads it
            assert c.wait("LOCAL_POSITION_NED", 10, lambda m: m.z < -5.8) is not None
            # no setpoint yet: refused
            ack = c.set_mode("OFFBOARD")
            assert ack is not None and ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            # one setpoint, then the switch: accepted (the signal is recent, within COM_OF_LOSS_T)
            target = (8.0, -4.0, -6.0)
            c.setpoint(*target)
            ack = c.set_mode("OFFBOARD")
            assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
            last = c.stream_setpoints(target, wall_s=6.0, rate_hz=20.0, until=lambda m: near(m, target, 0.1))
            assert near(last, target, 0.1) and c.mode() == "OFFBOARD"
            # stop streaming: Position mode after COM_OF_LOSS_T (1 vehicle s = 0.2 wall s); with no
            # RC it cannot run there, so it descends (tests/test_conformance)
            hb = c.wait("HEARTBEAT", 3, lambda m: (m.custom_mode >> 16) & 0xFF == 3)
            assert hb is not None and c.mode() == "POSCTL"
            assert srv.vehicle.mode == "POSCTL"
        finally:
            c.close()


def test_autopilot_version_params_intervals_and_unknown_commands():
    with mock_in_thread("px4", speedup=SPEEDUP) as (_srv, url):
        c = Client(url)
        try:
            c.wait_heartbeat()
            ack = c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
            av = c.wait("AUTOPILOT_VERSION", 3)
            for cap in ("MAVLINK2", "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_INT", "PARAM_FLOAT", "MISSION_INT"):
                assert av.capabilities & getattr(mavlink, "MAV_PROTOCOL_CAPABILITY_" + cap), cap
            assert c.command(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1).result == mavlink.MAV_RESULT_ACCEPTED
            assert c.wait("AUTOPILOT_VERSION", 3) is not None
            # REQUEST_MESSAGE for another message it has
            assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION).result == 0
            assert c.wait("HOME_POSITION", 3) is not None
            # unknown command: UNSUPPORTED, and via COMMAND_INT too
            assert c.command(mavlink.MAV_CMD_DO_DIGICAM_CONTROL).result == mavlink.MAV_RESULT_UNSUPPORTED
            c.conn.mav.command_int_send(1, 1, 0, mavlink.MAV_CMD_DO_DIGICAM_CONTROL, 0, 0, 0, 0, 0, 0, 0, 0, 0)
            ack = c.wait("COMMAND_ACK", 3, lambda m: m.command == mavlink.MAV_CMD_DO_DIGICAM_CONTROL)
            assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
            # PARAM protocol
            c.conn.mav.param_request_list_send(1, 1)
            seen = set()
            deadline = time.monotonic() + 3
            while time.monotonic() < deadline:
                pv = c.wait("PARAM_VALUE", 0.5)
                if pv is None:
                    break
                seen.add(pv.param_id)
                if len(seen) == pv.param_count:
                    break
            assert {"COM_OF_LOSS_T", "MPC_XY_VEL_MAX", "MIS_TAKEOFF_ALT"} <= seen
            c.conn.mav.param_set_send(1, 1, b"MPC_XY_VEL_MAX", 5.0, mavlink.MAV_PARAM_TYPE_REAL32)
            pv = c.wait("PARAM_VALUE", 3, lambda m: m.param_id == "MPC_XY_VEL_MAX")
            assert pv.param_value == 5.0
            c.conn.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
            pv = c.wait("PARAM_VALUE", 3, lambda m: m.param_id == "COM_OF_LOSS_T")
            assert pv.param_value == 1.0
            # SET_MESSAGE_INTERVAL: ATTITUDE from 10 Hz to 50 Hz (vehicle), counted in vehicle time
            ack = c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 20000)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
            times = []
            deadline = time.monotonic() + 2.0
            while time.monotonic() < deadline and len(times) < 60:
                m = c.wait("ATTITUDE", 0.5)
                if m is not None:
                    times.append(m.time_boot_ms)
            gaps = [b - a for a, b in itertools.pairwise(times[5:])]
            assert gaps and sorted(gaps)[len(gaps) // 2] == 20  # median 20 ms of vehicle time
            ack = c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, -1)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
            # Disabled: after its ACK (what came before was skipped while waiting for it) not one
            # ATTITUDE over 0.5 s of vehicle time, as LOCAL_POSITION_NED's time_boot_ms tells (at 50 Hz, 25).
            after = []

            def half_a_vehicle_second_on():
                m = c.conn.recv_match(blocking=True, timeout=0.1)
                if m is not None:
                    after.append(m)
                stamps = [x.time_boot_ms for x in after if x.get_type() == "LOCAL_POSITION_NED"]
                return len(stamps) >= 2 and stamps[-1] - stamps[0] >= 500

            wait_until(half_a_vehicle_second_on, 5.0, "0.5 s of vehicle time after the ACK", poll_s=0)
            assert "ATTITUDE" not in {m.get_type() for m in after}
        finally:
            c.close()


def test_several_links_and_tcpin():
    udp_port, tcp_port = free_udp_port(), free_tcp_port()
    links = [f"udpout:127.0.0.1:{udp_port}", f"tcpin:127.0.0.1:{tcp_port}"]
    with mock_in_thread("ardupilot", speedup=SPEEDUP, links=links) as (srv, _url):
        a = Client(f"udpin:127.0.0.1:{udp_port}")
        b = Client(f"tcp:127.0.0.1:{tcp_port}", sysid=246)
        try:
            assert a.wait_heartbeat() is not None
            assert b.wait_heartbeat() is not None  # every message goes out on every link
            # a command from either link is accepted; the mode shows on both
            assert b.set_mode("GUIDED").result == mavlink.MAV_RESULT_ACCEPTED
            assert a.wait("HEARTBEAT", 3, lambda m: m.custom_mode == 4) is not None
            assert a.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
            # the TCP client leaves and a new one connects: served again
            b.close()
            wait_until(lambda: srv.links[1].conn.port is None, 5.0, "the mock to see the TCP client leave")
            b = Client(f"tcp:127.0.0.1:{tcp_port}", sysid=247)
            assert b.wait("HEARTBEAT", 5, lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED) is not None
        finally:
            a.close()
            b.close()
        assert srv.vehicle.armed



def test_tcpin_backpressure_keeps_frames_whole():
    """A stalled TCP client: what the socket does not take waits; when the buffer limit is hit,
    whole new frames are dropped, never a part of one (a fake socket, deterministic)."""
    from sim.standins.mock_vehicle import links as links_mod

    class FakeSock:
        def __init__(self):
            self.out = bytearray()
            self.room = 0

        def send(self, b):
            if self.room <= 0:
                raise BlockingIOError
            n = min(self.room, len(b))
            self.out += b[:n]
            self.room -= n
            return n

    port = free_tcp_port()
    link = links_mod.Link(f"tcpin:127.0.0.1:{port}", 1, 1)
    try:
        fake = FakeSock()
        link.conn.port = fake
        frames = [b"\xfd" + i.to_bytes(2, "big") * 49 + b"\x00" for i in range(400)]  # distinct 100-byte "frames"
        old_limit = links_mod.TCP_TX_LIMIT_BYTES
        links_mod.TCP_TX_LIMIT_BYTES = 10_000
        try:
            for i, f in enumerate(frames):
                fake.room += 37 if i % 3 else 0  # the client reads slowly, in odd amounts
                link.write(f)
            fake.room = 10**9
            link.write(b"")  # flush
        finally:
            links_mod.TCP_TX_LIMIT_BYTES = old_limit
        out = bytes(fake.out)
        assert len(out) % 100 == 0 and link.write_errors > 0  # some frames dropped, whole
        got = [out[i:i + 100] for i in range(0, len(out), 100)]
        assert all(g in frames for g in got)
        idx = [frames.index(g) for g in got]
        assert idx == sorted(idx)  # in order
        link.conn.port = None
    finally:
        link.close()
