"""The MAVLink fault proxy (sim/standins/fault_proxy.py): its frame handling, its clock, the
mock's fault layer applied through it in both directions, and ``tuav fault-proxy`` between the
mock vehicle and a pymavlink client."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest
from mock_vehicle_support import REPO, Client, mock_process

from companion.core.errors import UserError
from companion.mavlink import mavlink
from sim.standins.fault_proxy import (
    ClockFromStamps,
    Endpoint,
    FaultProxy,
    FrameStream,
    check_link_faults_only,
    parse_url,
    time_boot_ms,
)
from sim.standins.faults import parse_faults
from sim.standins.netutil import free_udp_port, free_udp_ports


class _Sink:
    def write(self, _b) -> None:
        return


def _packer(sysid: int = 1, v1: bool = False) -> mavlink.MAVLink:
    m = mavlink.MAVLink(_Sink(), srcSystem=sysid, srcComponent=1)
    if v1:
        m.WIRE_PROTOCOL_VERSION = "1.0"
    return m


def _attitude(t_ms: int, mav=None) -> bytes:
    mav = mav or _packer()
    return mav.attitude_encode(t_ms, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav)


# ------------------------------------------------------------------ frames and time, no sockets
@pytest.mark.parametrize("v1", [False, True])
def test_time_boot_ms_read_from_the_header_matches_pymavlink(v1):
    mav = _packer(v1=v1)
    frames = {
        "ATTITUDE": mav.attitude_encode(123456, 0.1, 0.2, 0.3, 0, 0, 0),
        "LOCAL_POSITION_NED": mav.local_position_ned_encode(987654, 1, 2, 3, 0, 0, 0),
        "GLOBAL_POSITION_INT": mav.global_position_int_encode(4294967, 1, 2, 3, 4, 0, 0, 0, 0),
        "zero time (MAVLink 2 truncates the payload's trailing zeros)": mav.attitude_encode(0, 0, 0, 0, 0, 0, 0),
    }
    parser = mavlink.MAVLink(None)
    for name, msg in frames.items():
        frame = msg.pack(mav)
        decoded = parser.parse_buffer(frame)[0]
        assert time_boot_ms(decoded.get_msgId(), frame) == decoded.time_boot_ms, name
    hb = mav.heartbeat_encode(2, 12, 0, 0, 0).pack(mav)
    assert time_boot_ms(mavlink.MAVLINK_MSG_ID_HEARTBEAT, hb) is None


def test_a_stream_cut_anywhere_gives_back_every_frame_in_order():
    mav = _packer()
    frames = [_attitude(1000 * i, mav) for i in range(5)] + [mav.heartbeat_encode(2, 12, 0, 0, 0).pack(mav)]
    junk = b"\x01\x02junk"
    data = frames[0] + frames[1] + junk + b"".join(frames[2:])
    for cut in range(1, len(data)):
        fs = FrameStream(stream=True)
        items = fs.feed(data[:cut]) + fs.feed(data[cut:])
        got = [f for m, f in items if m is not None]
        assert got == frames, cut
        assert b"".join(f for _, f in items) == data, cut  # nothing lost, nothing added


def test_a_datagram_is_split_as_it_is_and_a_truncated_frame_goes_on_as_junk():
    a, b = _attitude(5), _attitude(6)
    fs = FrameStream(stream=False)
    items = fs.feed(a + b[:7])
    assert [m for m, _ in items] == [mavlink.MAVLINK_MSG_ID_ATTITUDE, None]
    assert fs.feed(b[7:])[0][0] is None  # nothing was held back for the next datagram


def test_clock_runs_on_between_stamps_and_never_goes_back():
    wall = [100.0]
    c = ClockFromStamps(speedup=10.0, wall=lambda: wall[0])
    assert c.now() == 0.0 and not c.started
    wall[0] += 0.2  # no stamp yet: from 0 at the start, by the wall clock
    assert c.now() == pytest.approx(2.0)
    c.stamp(5000)
    wall[0] += 0.1
    assert c.now() == pytest.approx(6.0)
    c.stamp(5500)  # an older stamp (frames overtaken): time stays where it was
    assert c.now() == pytest.approx(6.0)
    assert c.wall_until(7.0) == pytest.approx(0.1)


def test_urls_other_than_loopback_udp_or_tcp_are_refused():
    assert parse_url("udpin:127.0.0.1:14540", "--autopilot") == ("udpin", 14540)
    assert parse_url("tcp:localhost:5760", "--autopilot") == ("tcp", 5760)
    for bad in ("udpin:0.0.0.0:14540", "tcpin:127.0.0.1:5760", "udp:127.0.0.1:0", "/dev/ttyUSB0", "udpout:10.1.1.1:5"):
        with pytest.raises(UserError, match="--autopilot"):
            parse_url(bad, "--autopilot")
    with pytest.raises(UserError, match="nak"):
        check_link_faults_only(parse_faults("loss=0.1,nak=arm"))


# ------------------------------------------------------------------ the proxy on loopback sockets
class _Wires:
    """A fake autopilot and a fake companion on loopback, with the proxy between them. The
    speed-up is tiny, so vehicle time is what the autopilot's stamps say, and nothing else."""

    def __init__(self, spec: str, seed: int = 0):
        p_ap, p_comp = free_udp_ports(2)
        self.ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.ap.bind(("127.0.0.1", 0))
        self.comp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.comp.bind(("127.0.0.1", p_comp))
        for s in (self.ap, self.comp):
            s.settimeout(0.2)
        self.proxy = FaultProxy(Endpoint(f"udpin:127.0.0.1:{p_ap}", "--autopilot"),
                                Endpoint(f"udpout:127.0.0.1:{p_comp}", "--companion"),
                                parse_faults(spec), speedup=1e-6, seed=seed)
        self.ap_addr = ("127.0.0.1", p_ap)
        self.proxy_comp_addr = None

    def from_autopilot(self, frame: bytes) -> None:
        self.ap.sendto(frame, self.ap_addr)
        self.proxy.poll(0.2)

    def from_companion(self, frame: bytes) -> None:
        self.comp.sendto(frame, self.proxy_comp_addr)
        self.proxy.poll(0.2)

    def drain(self, sock: socket.socket) -> list[bytes]:
        out = []
        sock.settimeout(0.05)
        with contextlib.suppress(TimeoutError):
            while True:
                data, addr = sock.recvfrom(65536)
                if sock is self.comp:
                    self.proxy_comp_addr = addr
                out.append(data)
        return out

    def close(self) -> None:
        self.proxy.close()
        self.ap.close()
        self.comp.close()


def test_loss_is_applied_to_whole_frames_in_both_directions_and_is_seeded():
    n = 400

    def run(seed):
        w = _Wires("loss=0.2", seed)
        try:
            mav_c = _packer(sysid=191)
            w.from_autopilot(_attitude(0))
            while not w.drain(w.comp):  # until one gets through: then the companion's address is known
                w.from_autopilot(_attitude(0))
            comp, ap = [], []
            for i in range(n):
                w.ap.sendto(_attitude(10 * i), w.ap_addr)
                w.comp.sendto(mav_c.heartbeat_encode(18, 8, 0, 0, 4).pack(mav_c), w.proxy_comp_addr)
                if i % 50 == 49:  # well within the sockets' buffers
                    for _ in range(3):
                        w.proxy.poll(0.01)
                    comp, ap = comp + w.drain(w.comp), ap + w.drain(w.ap)
            return comp, ap, w.proxy.stats()
        finally:
            w.close()

    comp, ap, st = run(3)
    parser = mavlink.MAVLink(None)
    assert all(len(parser.parse_buffer(d)) == 1 for d in comp + ap)  # whole frames, CRC intact
    f = st["faults"]
    assert st["companion"]["received_frames"] == n
    assert 0.15 < f["dropped_out"] / st["autopilot"]["received_frames"] < 0.25
    assert 0.15 < f["dropped_in"] / n < 0.25
    assert len(ap) == n - f["dropped_in"]
    assert run(3)[2]["faults"] == f  # same seed, same draws


def test_latency_holds_a_frame_until_the_autopilots_clock_has_run_on():
    w = _Wires("latency_ms=50")
    try:
        w.from_autopilot(_attitude(1000))
        assert w.drain(w.comp) == []            # held: vehicle time 1.000 s, due at 1.050 s
        w.from_autopilot(_attitude(1040))
        assert w.drain(w.comp) == []
        w.from_autopilot(_attitude(1050))
        got = w.drain(w.comp)
        assert got == [_attitude(1000)]         # due now; the later ones are still held
        assert w.proxy.stats()["faults"]["delayed"] == 3
    finally:
        w.close()


def test_a_blackout_drops_everything_both_ways_from_its_start_to_its_end():
    w = _Wires("blackout=2:1")
    try:
        mav_c = _packer(sysid=191)
        hb = mav_c.heartbeat_encode(18, 8, 0, 0, 4).pack(mav_c)
        w.from_autopilot(_attitude(1900))
        assert len(w.drain(w.comp)) == 1
        w.from_autopilot(_attitude(2000))       # in the blackout: dropped, and so is the reply
        assert w.drain(w.comp) == []
        w.from_companion(hb)
        assert w.drain(w.ap) == []
        w.from_autopilot(_attitude(3000))       # over
        assert len(w.drain(w.comp)) == 1
        w.from_companion(hb)
        assert w.drain(w.ap) == [hb]
        f = w.proxy.stats()["faults"]
        assert (f["blackout_out"], f["blackout_in"]) == (1, 1)
    finally:
        w.close()


# ------------------------------------------------------------------ tuav fault-proxy against the mock
def test_fault_proxy_between_the_mock_and_a_client(tmp_path):
    p_ap, p_comp = free_udp_port(), free_udp_port()
    events = tmp_path / "proxy.jsonl"
    speedup = 5.0
    proxy = subprocess.Popen(
        [sys.executable, "-m", "sim.cli", "fault-proxy", "--autopilot", f"udpin:127.0.0.1:{p_ap}",
         "--companion", f"udpout:127.0.0.1:{p_comp}", "--faults", "loss=0.1,latency_ms=50,blackout=4:2",
         "--speedup", f"{speedup:g}", "--events", str(events), "--max-wall-s", "60"],
        cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    client = Client(f"udpin:127.0.0.1:{p_comp}")
    try:
        with mock_process("--link", f"udpout:127.0.0.1:{p_ap}", "--speedup", f"{speedup:g}"):
            assert client.wait_heartbeat(10.0) is not None
            stamps = []
            deadline = time.monotonic() + 20.0
            while time.monotonic() < deadline and (not stamps or stamps[-1] < 7.0):
                m = client.wait("ATTITUDE", 1.0)
                if m is not None:
                    stamps.append(m.time_boot_ms / 1000.0)
            # the companion -> vehicle direction too: a request answered through the proxy (10 % loss: retried)
            ack = None
            for _ in range(10):
                ack = client.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                     timeout_s=1.0)
                if ack is not None:
                    break
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert stamps and stamps[-1] >= 7.0
        # 50 ms of latency: a frame stamped just before 4 s falls due inside the blackout and is dropped too
        assert not [t for t in stamps if 4.0 - 0.04 <= t < 6.0 - 0.06], stamps
        assert [t for t in stamps if t < 4.0] and [t for t in stamps if t >= 6.0]
    finally:
        client.close()
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proxy.pid, signal.SIGTERM)
        _, err = proxy.communicate(timeout=10)
    assert proxy.returncode == 0, err
    recs = [json.loads(line) for line in events.read_text().splitlines()]
    kinds = [r["event"] for r in recs]
    assert kinds[0] == "start" and kinds[-1] == "stop"
    start = next(r for r in recs if r["event"] == "fault_blackout_start")
    end = next(r for r in recs if r["event"] == "fault_blackout_end")
    # logged at the first poll past the edge (a poll at least every 50 ms wall: 0.25 vehicle s at 5x,
    # more when the machine does not schedule the proxy)
    assert 4.0 <= start["t_vehicle_s"] < 5.0 and 6.0 <= end["t_vehicle_s"] < 7.0
    f, ap = recs[-1]["faults"], recs[-1]["autopilot"]
    assert 0.05 < f["dropped_out"] / ap["received_frames"] < 0.15
    assert f["blackout_out"] > 0 and f["delayed"] > 0


# ------------------------------------------------------------------ tuav demo --autopilot-sitl --faults
@pytest.mark.parametrize("opts, match", [
    ({"faults": "loss=0.1,override=30"}, "override act inside the vehicle"),
    ({"faults": "refuse_mode=offboard"}, "refuse_mode"),
    ({"injector": "unsigned"}, "--intruder"),
])
def test_demo_on_a_sitl_refuses_faults_the_proxy_cannot_apply_before_anything_starts(opts, match):
    from sim.e2e.demo import DemoOptions, prepare

    with pytest.raises(UserError, match=match):
        prepare(DemoOptions(autopilot_sitl="px4", **opts), say=lambda _t: None)


def test_demo_sitl_param_argument():
    import argparse

    from sim.commands.demo import parse_sitl_params

    ns = argparse.Namespace(sitl_param=["com_obl_rc_act=5", "COM_OF_LOSS_T=1.5"], autopilot_sitl="px4")
    assert parse_sitl_params(ns) == {"COM_OBL_RC_ACT": 5.0, "COM_OF_LOSS_T": 1.5}
    for bad in (["X"], ["=3"], ["A B=1"], ["COM_OBL_RC_ACT=five"]):
        with pytest.raises(UserError, match="--sitl-param"):
            parse_sitl_params(argparse.Namespace(sitl_param=bad, autopilot_sitl="px4"))
    with pytest.raises(UserError, match="only with --autopilot-sitl"):
        parse_sitl_params(argparse.Namespace(sitl_param=["A=1"], autopilot_sitl=None))


def test_the_proxys_events_join_the_demos_and_its_counters_are_read(tmp_path):
    from sim.e2e.demo import merged_events, stop_record

    path = tmp_path / "fault-proxy-events.jsonl"
    recs = [{"t_vehicle_s": 0.3, "src": "fault_proxy", "event": "start"},
            {"t_vehicle_s": 85.0, "src": "fault_proxy", "event": "fault_blackout_start"},
            {"t_vehicle_s": 88.0, "src": "fault_proxy", "event": "fault_blackout_end"},
            {"t_vehicle_s": 200.0, "src": "fault_proxy", "event": "stop", "faults": {"blackout_in": 23}}]
    path.write_text("".join(json.dumps(r) + "\n" for r in recs))
    ev = merged_events(tmp_path / "none", {}, tmp_path / "no-mock.jsonl", {}, path)
    assert [(e["source"], e["event"]) for e in ev] == [("proxy", "fault_blackout_start"),
                                                       ("proxy", "fault_blackout_end")]
    assert stop_record(path)["faults"] == {"blackout_in": 23}
