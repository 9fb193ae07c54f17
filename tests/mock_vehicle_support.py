"""Helpers for the mock-vehicle tests: run the mock in a thread or a process, and a small
pymavlink client with bounded waits."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from companion.mavlink import mavlink, mavutil
from sim.standins.faults import FaultSpec
from sim.standins.mock_vehicle import FLAVOURS, MockVehicleServer, ServerConfig, VehicleConfig
from sim.standins.mock_vehicle.events import NullLog
from sim.standins.netutil import free_udp_port

REPO = Path(__file__).resolve().parents[1]
POS_ONLY_MASK = 0b110111111000  # SET_POSITION_TARGET_LOCAL_NED: position only, yaw/yaw rate ignored


@contextlib.contextmanager
def mock_in_thread(flavour: str = "px4", speedup: float = 1.0, links: list[str] | None = None,
                   faults: FaultSpec | None = None, signing_key: bytes | None = None, seed: int = 0, **vehicle_kw):
    """A running MockVehicleServer; yields (server, client_url) with the client side of link 0."""
    port = free_udp_port()
    links = links or [f"udpout:127.0.0.1:{port}"]
    cfg = ServerConfig(links=links, vehicle=VehicleConfig(flavour=FLAVOURS[flavour], **vehicle_kw), speedup=speedup,
                       faults=faults or FaultSpec(), signing_key=signing_key, seed=seed)
    server = MockVehicleServer(cfg, NullLog())
    server.open()
    th = threading.Thread(target=server.serve, daemon=True)
    th.start()
    try:
        yield server, f"udpin:127.0.0.1:{port}"
    finally:
        server.request_stop()
        th.join(5)
        assert not th.is_alive(), "mock vehicle thread did not stop"


@contextlib.contextmanager
def mock_process(*args: str, stderr_path: Path | None = None):
    """``tuav mock-vehicle ARGS`` as a process in its own group; killed (group) on exit."""
    err = open(stderr_path, "w") if stderr_path else subprocess.DEVNULL  # noqa: SIM115 - closed below
    p = subprocess.Popen([sys.executable, "-m", "sim.cli", "mock-vehicle", *args], cwd=REPO,
                         stdout=subprocess.DEVNULL, stderr=err, start_new_session=True)
    try:
        yield p
    finally:
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
        p.wait(10)
        if stderr_path:
            err.close()


class Client:
    """A pymavlink GCS/companion with bounded waits."""

    def __init__(self, url: str, sysid: int = 245, compid: int = 190):
        self.conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=compid)
        self.target = (1, 1)

    def close(self) -> None:
        self.conn.close()

    def wait(self, mtype: str | list[str], timeout_s: float = 5.0, cond=None):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            wait_s = min(0.2, max(0.01, deadline - time.monotonic()))
            m = self.conn.recv_match(type=mtype, blocking=True, timeout=wait_s)
            if m is not None and (cond is None or cond(m)):
                return m
        return None

    def wait_heartbeat(self, timeout_s: float = 5.0):
        hb = self.wait("HEARTBEAT", timeout_s, lambda m: m.get_srcSystem() == self.target[0])
        return hb

    def command(self, cmd: int, *params: float, timeout_s: float = 3.0):
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(*self.target, cmd, 0, *p)
        return self.wait("COMMAND_ACK", timeout_s, lambda m: m.command == cmd)

    def set_mode(self, mode: str, timeout_s: float = 3.0):
        """DO_SET_MODE the way pymavlink's mavutil does it for this autopilot; the ACK."""
        self.conn.set_mode(mode)
        return self.wait("COMMAND_ACK", timeout_s, lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE)

    def setpoint(self, x: float, y: float, z: float) -> None:
        self.conn.mav.set_position_target_local_ned_send(0, *self.target, mavlink.MAV_FRAME_LOCAL_NED, POS_ONLY_MASK,
                                                         x, y, z, 0, 0, 0, 0, 0, 0, 0, 0)

    def mode(self) -> str:
        return self.conn.flightmode

    def stream_setpoints(self, xyz, wall_s: float, rate_hz: float = 20.0, until=None):
        """Send setpoints at ``rate_hz`` wall for up to ``wall_s``; returns the last LOCAL_POSITION_NED."""
        last = None
        deadline = time.monotonic() + wall_s
        while time.monotonic() < deadline:
            self.setpoint(*xyz)
            t_next = time.monotonic() + 1.0 / rate_hz
            while time.monotonic() < t_next:
                m = self.conn.recv_match(blocking=True, timeout=max(0.001, t_next - time.monotonic()))
                if m is not None and m.get_type() == "LOCAL_POSITION_NED":
                    last = m
            if until is not None and last is not None and until(last):
                break
        return last


def near(m, xyz, tol_m: float = 0.3) -> bool:
    return m is not None and max(abs(m.x - xyz[0]), abs(m.y - xyz[1]), abs(m.z - xyz[2])) <= tol_m
