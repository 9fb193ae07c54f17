"""On PX4 SIH: a pilot who switches PX4 to Position while the companion's setpoint stream is paused
is a pilot, not PX4's setpoint-loss fallback, and the companion stays passive (docs/companion.md,
"Failsafe table"). PX4's own fallback after a blackout still resumes: tests/test_sitl_faults.py.

The pause: the companion process is stopped (SIGSTOP) for a few vehicle seconds, longer than the
1 s the companion reads as a pause, shorter than COM_OF_LOSS_T (set to 20 s here) so that PX4
itself does not fall back. A test-only pilot on PX4's payload link (14280/14030) streams
MANUAL_CONTROL (centred sticks, as a joystick through a ground station) and, 3 vehicle s into the
pause, switches to Position; the companion, continued, reads POSCTL in its backlog with no failsafe
reported."""

from __future__ import annotations

import signal
import threading
import time

import pytest

from companion import autopilot as ap
from companion.mavlink import mavlink
from sim.e2e.demo import read_jsonl
from sim.e2e.sitl_fault_runs import SitlFlight, wait_until
from sim.standins.sitl import Sitl
from tests.sitl_support import require_sitl

SPEEDUP = 4.0
PAUSE_WALL_S = 1.0  # at least, after the switch is seen
# The pilot switches once the pause is longer than PX4's stock COM_OF_LOSS_T (1 s) would allow, in
# PX4's own vehicle time. Earlier, the switch is no candidate for PX4's fallback at all (it could not
# have fallen back yet), and the companion rightly reads a pilot either way.
SWITCH_AFTER_VEHICLE_S = 3.0
PARAMS = {"COM_OBL_RC_ACT": 5, "COM_OF_LOSS_T": 20.0, "COM_RC_IN_MODE": 1}  # 1: MAVLink joystick input only
MANUAL_CONTROL_PERIOD_S = 0.05  # paces the pilot's stick stream (20 Hz), as a joystick sends it
POSCTL = ap.px4_mode("POSCTL")


class Pilot:
    """A pilot at a ground station: MANUAL_CONTROL at 20 Hz from a thread, mode switches by command."""

    def __init__(self, sitl: Sitl):
        self.conn = sitl.mavlink_connection(f"udpin:127.0.0.1:{14030 + sitl.instance}", source_system=255,
                                            source_component=190)
        self.target = sitl.sysid
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._sticks, daemon=True)

    def _sticks(self) -> None:
        while not self.stop.is_set():
            self.conn.mav.manual_control_send(self.target, 0, 0, 500, 0, 0)
            time.sleep(MANUAL_CONTROL_PERIOD_S)  # paces the sender

    def mode(self, timeout_s: float = 5.0) -> int | None:
        hb = self.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=timeout_s)
        while hb is not None and hb.get_srcSystem() != self.target:
            hb = self.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=timeout_s)
        return None if hb is None else hb.custom_mode

    def vehicle_s(self, timeout_s: float = 5.0) -> float | None:
        """PX4's vehicle time, from the next timestamped message on the pilot's link."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.conn.recv_match(blocking=True, timeout=0.2)
            if m is not None and m.get_srcSystem() == self.target and isinstance(getattr(m, "time_boot_ms", None), int):
                return m.time_boot_ms / 1000.0
        return None

    def wait_vehicle_s(self, seconds: float, timeout_s: float = 20.0) -> bool:
        """Until ``seconds`` of PX4's vehicle time have passed (bounded in wall time)."""
        t0 = self.vehicle_s()
        deadline = time.monotonic() + timeout_s
        while t0 is not None and time.monotonic() < deadline:
            t = self.vehicle_s()
            if t is not None and t - t0 >= seconds:
                return True
        return False

    def switch(self, spec: ap.ModeSpec) -> None:
        self.conn.mav.command_long_send(self.target, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, spec.param2, spec.param3,
                                        0, 0, 0, 0)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2)
        self.conn.close()


@pytest.mark.sitl
def test_pilot_switch_to_position_during_a_stream_pause_leaves_the_companion_passive(tmp_path):
    require_sitl("px4")
    with Sitl("px4", speedup=SPEEDUP) as sitl:
        sitl.set_params(PARAMS)
        flight = SitlFlight(sitl, tmp_path, speedup=SPEEDUP, max_wall_s=300.0)
        pilot = None
        try:
            comp = flight.companion("c1")
            log = tmp_path / "c1" / "flight_log.jsonl"
            assert wait_until(lambda: any(r.get("type") == "decision" and r.get("k", -1) >= 2
                                          for r in read_jsonl(log)), 150.0), "\n".join(comp.lines[-30:])
            pilot = Pilot(sitl)
            assert pilot.mode() is not None, "no HEARTBEAT on the pilot's link"
            pilot.thread.start()
            time.sleep(1.0)  # paces: PX4 has seen the joystick before the switch (manual control valid)
            comp.proc.send_signal(signal.SIGSTOP)
            try:
                assert pilot.wait_vehicle_s(SWITCH_AFTER_VEHICLE_S), "PX4's vehicle time stood still"
                pilot.switch(POSCTL)
                assert wait_until(lambda: ap.in_mode(ap.PX4, pilot.mode() or 0, POSCTL), 5.0), "PX4 refused POSCTL"
                time.sleep(PAUSE_WALL_S)  # paces the pause: a HEARTBEAT in POSCTL queued for the companion
            finally:
                comp.proc.send_signal(signal.SIGCONT)

            def reaction():
                kinds = [r.get("event") for r in read_jsonl(log)]
                return next((k for k in kinds if k in ("pilot_override", "failsafe_mode_lost")), None)
            assert wait_until(reaction, 20.0) == "pilot_override", [r.get("event") for r in read_jsonl(log)]
            events = [r for r in read_jsonl(log) if r.get("type") == "event"]
            override = next(e for e in events if e["event"] == "pilot_override")
            assert override["reason"].startswith("mode changed to POSCTL")
            # the companion never takes the vehicle back: PX4 stays in Position
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline:
                assert ap.in_mode(ap.PX4, pilot.mode() or 0, POSCTL)
            assert not any(e["event"] in ("failsafe_resume_wait", "failsafe_cleared") for e in events)
        finally:
            if pilot is not None:
                pilot.close()
            flight.stop()
