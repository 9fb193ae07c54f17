"""The conformance suite's targets (the mock in both flavours, PX4 SIH, ArduCopter SITL) and a
pymavlink client that keeps time in the vehicle's clock.

Every target is started fresh for each test (a SITL at a modest speed-up: PX4 SIH 5x, ArduCopter
10x, both within 2 s / 4 s of wall time to ready) and stopped after it, so no test sees another's
vehicle state (a PX4 that has just failed safe refuses to re-arm for a while).
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from polling import wait_until

from companion.mavlink import mavlink, mavutil
from sim.standins.netutil import free_udp_ports

REPO = Path(__file__).resolve().parents[1]
POS_ONLY_MASK = 0b110111111000  # SET_POSITION_TARGET_LOCAL_NED: position only, yaw/yaw rate ignored
TARGETS = ("mock-px4", "mock-ardupilot", "px4-sih", "arducopter-sitl")
SITL_SPEEDUP = {"px4": 5.0, "ardupilot": 10.0}
MOCK_SPEEDUP = 5.0


class Target:
    """One autopilot under test: how to start it, reach its links and run a client beside it."""

    name: str
    flavour: str
    speedup: float
    is_mock: bool
    sysid: int = 1

    def start(self) -> Target:
        raise NotImplementedError

    def stop(self) -> None:
        raise NotImplementedError

    def url(self, link: int) -> str:
        raise NotImplementedError

    def in_ns(self, fn, *a, **kw):
        return fn(*a, **kw)

    def ns_argv(self, argv: list[str]) -> list[str]:
        return argv

    def client(self, link: int = 0, sysid: int = 191, compid: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER) -> VClient:
        c = self.in_ns(VClient, self.url(link), self.speedup, self.sysid, sysid, compid)
        c.flavour = self.flavour
        return c

    def log_tail(self) -> str:
        return ""


class MockTarget(Target):
    def __init__(self, flavour: str):
        self.name, self.flavour, self.speedup, self.is_mock = f"mock-{flavour}", flavour, MOCK_SPEEDUP, True
        self.proc: subprocess.Popen | None = None
        self.ports: list[int] = []

    def start(self) -> MockTarget:
        self.ports = free_udp_ports(2)
        links = [x for p in self.ports for x in ("--link", f"udpout:127.0.0.1:{p}")]
        self.proc = subprocess.Popen([sys.executable, "-m", "sim.cli", "mock-vehicle", *links, "--flavour",
                                      self.flavour, "--speedup", f"{self.speedup:g}", "--max-vehicle-s", "3000"],
                                     cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                     start_new_session=True)
        return self

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)

    def url(self, link: int) -> str:
        return f"udpin:127.0.0.1:{self.ports[link]}"


class SitlTarget(Target):
    def __init__(self, autopilot: str):
        from sim.standins.sitl import Sitl

        self.name = "px4-sih" if autopilot == "px4" else "arducopter-sitl"
        self.flavour, self.speedup, self.is_mock = autopilot, SITL_SPEEDUP[autopilot], False
        self.sitl = Sitl(autopilot, speedup=self.speedup)

    def start(self) -> SitlTarget:
        self.sitl.start()
        self.sysid = self.sitl.sysid
        return self

    def stop(self) -> None:
        self.sitl.stop()

    def url(self, link: int) -> str:
        return self.sitl.companion_url if link == 0 else self.sitl.second_url

    def in_ns(self, fn, *a, **kw):
        return self.sitl.in_namespace(fn, *a, **kw)

    def ns_argv(self, argv: list[str]) -> list[str]:
        return self.sitl.nsenter_argv(argv)

    def log_tail(self) -> str:
        return self.sitl.log_text()[-3000:]


def make_target(name: str) -> Target:
    return {"mock-px4": lambda: MockTarget("px4"), "mock-ardupilot": lambda: MockTarget("ardupilot"),
            "px4-sih": lambda: SitlTarget("px4"), "arducopter-sitl": lambda: SitlTarget("ardupilot")}[name]()


class VClient:
    """A pymavlink client on one link that tracks the vehicle's state and clock while it waits.

    Every wait is bounded in vehicle time (from the autopilot's time_boot_ms) and, as a safety
    net, in wall time. While waiting it keeps its 1 Hz HEARTBEAT and, if set, a position setpoint
    stream at ``sp_rate_hz`` of vehicle time."""

    def __init__(self, url: str, speedup: float, target_sysid: int, sysid: int, compid: int):
        def try_open():
            try:
                return mavutil.mavlink_connection(url, source_system=sysid, source_component=compid, retries=0)
            except OSError:
                return None

        self.conn = wait_until(try_open, 10.0, f"{url} to take a connection", 0.2)  # a TCP port may still be opening
        self.speedup = speedup
        self.target = (target_sysid, 1)
        self.flavour = ""
        self.v_s: float | None = None  # latest vehicle time seen
        self.v_wall = 0.0
        self.hb = None
        self.hb_count = 0
        self.pos = None  # latest LOCAL_POSITION_NED
        self.landed_state: int | None = None
        self.sys_status = None
        self.texts: list[str] = []
        self.acks: list = []
        self.params: dict[str, object] = {}
        self.counts: dict[str, int] = {}
        self.times: dict[str, list[float]] = {}
        self.record: set[str] = set()
        self.setpoint: tuple[float, float, float] | None = None
        self.sp_rate_hz = 10.0
        self._next_sp_v = 0.0
        self._next_hb_wall = 0.0
        self.sent_setpoints = 0
        self.heartbeats = True
        self.also: list[VClient] = []  # other clients kept current while this one waits
        self.inbox: list | None = None  # when a list: every message received, for an exchange (ClientLink)

    # ---------------------------------------------------------------- time
    def now_v(self) -> float:
        """Vehicle time now: the latest timestamp plus the wall time since, at the nominal speed-up."""
        if self.v_s is None:
            return 0.0
        return self.v_s + (time.monotonic() - self.v_wall) * self.speedup

    # ---------------------------------------------------------------- receive / send
    def _handle(self, m) -> None:
        t = m.get_type()
        if t == "BAD_DATA" or m.get_srcSystem() != self.target[0] or m.get_srcComponent() != 1:
            return
        self.counts[t] = self.counts.get(t, 0) + 1
        tb = getattr(m, "time_boot_ms", None)
        if isinstance(tb, int):
            v = m.time_boot_ms / 1000.0
            if self.v_s is None or v >= self.v_s:
                self.v_s, self.v_wall = v, time.monotonic()
            if t in self.record:
                self.times.setdefault(t, []).append(v)
        if t == "HEARTBEAT":
            self.hb = m
            self.hb_count += 1
        elif t == "LOCAL_POSITION_NED":
            self.pos = m
        elif t == "EXTENDED_SYS_STATE":
            self.landed_state = m.landed_state
        elif t == "SYS_STATUS":
            self.sys_status = m
        elif t == "STATUSTEXT":
            self.texts.append(str(m.text))
        elif t == "COMMAND_ACK":
            self.acks.append(m)
        elif t == "PARAM_VALUE":
            self.params[m.param_id] = m

    def spin(self, wall_s: float = 0.005) -> None:
        w = time.monotonic()
        if self.heartbeats and w >= self._next_hb_wall:
            self._next_hb_wall = w + 1.0
            self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                         mavlink.MAV_STATE_ACTIVE)
        if self.setpoint is not None and self.now_v() >= self._next_sp_v:
            self.send_setpoint(*self.setpoint)
            self._next_sp_v = max(self._next_sp_v + 1.0 / self.sp_rate_hz, self.now_v() - 0.5 / self.sp_rate_hz)
        for other in self.also:
            other.spin(0.0)
        m = self.conn.recv_match(blocking=wall_s > 0, timeout=wall_s if wall_s > 0 else None)
        while m is not None:
            self._handle(m)
            if self.inbox is not None:
                self.inbox.append(m)
            m = self.conn.recv_match(blocking=False)

    def send_setpoint(self, x: float, y: float, z: float) -> None:
        self.conn.mav.set_position_target_local_ned_send(int(self.now_v() * 1000) & 0xFFFFFFFF, *self.target,
                                                         mavlink.MAV_FRAME_LOCAL_NED, POS_ONLY_MASK,
                                                         x, y, z, 0, 0, 0, 0, 0, 0, 0, 0)
        self.sent_setpoints += 1

    def stream(self, xyz: tuple[float, float, float] | None) -> None:
        """Stream this setpoint from now on (None: stop streaming)."""
        self.setpoint = xyz
        self._next_sp_v = self.now_v()

    def wait(self, pred, vehicle_s: float, what: str = "", wall_s: float | None = None):
        """Spin until pred() is truthy; its value, or None after vehicle_s (or the wall cap)."""
        wall_cap = wall_s if wall_s is not None else 20.0 + 3.0 * vehicle_s / self.speedup
        w0 = time.monotonic()
        v0 = None
        while True:
            r = pred()
            if r:
                return r
            if self.v_s is not None:
                v0 = self.now_v() if v0 is None else v0
                if self.now_v() - v0 > vehicle_s:
                    return None
            if time.monotonic() - w0 > wall_cap:
                return None
            self.spin()

    def run_for(self, vehicle_s: float) -> None:
        self.wait(lambda: False, vehicle_s)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.conn.close()

    # ---------------------------------------------------------------- requests
    def connect(self) -> None:
        """Wait for the HEARTBEAT and a clock; ask for the messages the tests read on this link."""
        assert self.wait(lambda: self.hb is not None, 30.0, wall_s=30.0), "no HEARTBEAT"
        for msg_id, hz in ((mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10.0),
                           (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2.0), (mavlink.MAVLINK_MSG_ID_SYS_STATUS, 1.0),
                           (mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, 2.0)):
            self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)
        assert self.wait(lambda: self.pos is not None and self.v_s is not None, 10.0), "no LOCAL_POSITION_NED"

    def command(self, cmd: int, *params: float, vehicle_s: float = 3.0, retries: int = 2):
        """COMMAND_LONG, resent without an ACK; the COMMAND_ACK (None without one)."""
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(retries + 1):
            n = len(self.acks)
            self.conn.mav.command_long_send(*self.target, cmd, attempt, *p)
            ack = self.wait(lambda n=n: next((a for a in self.acks[n:] if a.command == cmd
                                              and a.result != mavlink.MAV_RESULT_IN_PROGRESS), None), vehicle_s)
            if ack is not None:
                return ack
        return None

    def set_mode(self, name: str):
        """MAV_CMD_DO_SET_MODE with the flavour's custom mode; the ACK."""
        from companion import autopilot as ap
        if self.flavour == "px4":
            main, _, sub = name.partition(".")
            spec = ap.px4_mode(main, sub or None)
        else:
            spec = ap.copter_mode(name)
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                            spec.param2, spec.param3)

    def mode_is(self, name: str) -> bool:
        from companion import autopilot as ap
        if self.hb is None:
            return False
        if self.flavour == "px4":
            main, _, sub = name.partition(".")
            spec = ap.px4_mode(main, sub or None)
        else:
            spec = ap.copter_mode(name)
        return ap.in_mode(self.flavour, self.hb.custom_mode, spec)

    def mode_name(self) -> str:
        from companion import autopilot as ap
        return "-" if self.hb is None else ap.mode_name(self.flavour, self.hb.custom_mode)

    @property
    def armed(self) -> bool:
        return self.hb is not None and bool(self.hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def param(self, name: str, vehicle_s: float = 3.0):
        """PARAM_REQUEST_READ; the PARAM_VALUE (None without one)."""
        for _ in range(3):
            self.params.pop(name, None)
            self.conn.mav.param_request_read_send(*self.target, name.encode(), -1)
            m = self.wait(lambda: self.params.get(name), vehicle_s)
            if m is not None:
                return m
        return None

    def set_param(self, name: str, value: float, ptype: int):
        for _ in range(3):
            self.params.pop(name, None)
            self.conn.mav.param_set_send(*self.target, name.encode(), float(value), ptype)
            m = self.wait(lambda: self.params.get(name), 3.0)
            if m is not None:
                return m
        return None

    def horizontal_error(self, xyz) -> float:
        return math.hypot(self.pos.x - xyz[0], self.pos.y - xyz[1])

    def diagnostics(self) -> str:
        return (f"mode {self.mode_name()}, armed {self.armed}, v {self.now_v():.1f} s, pos "
                f"{None if self.pos is None else (round(self.pos.x, 2), round(self.pos.y, 2), round(self.pos.z, 2))}, "
                f"landed_state {self.landed_state}, texts {self.texts[-8:]}")


class ClientLink:
    """A VClient as the companion's stand-alone exchanges (companion.ekf_origin, fence_upload) see a
    link: ``poll()`` is one spin (the client's HEARTBEAT and setpoint stream go on) and returns what
    it received; ``send()`` sends."""

    def __init__(self, client: VClient):
        self.client = client
        client.inbox = []

    def poll(self) -> list:
        self.client.spin(0.01)
        got, self.client.inbox = self.client.inbox, []
        return got

    def send(self, msg) -> None:
        self.client.conn.mav.send(msg)
