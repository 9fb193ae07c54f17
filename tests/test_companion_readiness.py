"""companion/readiness.py: the companion arms only once the autopilot reports ready (SYS_STATUS
pre-arm health bit, a local position), and says clearly what was missing on timeout."""

from __future__ import annotations

import pytest

from companion import autopilot as ap
from companion.mavlink import mavlink
from companion.readiness import PREARM, Readiness, wait_until_ready


class _Status:
    def __init__(self, present: int, health: int):
        self.onboard_control_sensors_present = present
        self.onboard_control_sensors_health = health


class _V:
    pos = None


class _Clock:
    speedup = 1.0

    def __init__(self):
        self.t = 0.0

    def now(self):
        return self.t


class _Comp:
    """Enough of a Companion: wait_for runs a script of vehicle messages, one per spin."""

    def __init__(self, script):
        self.readiness, self.v, self.clock = Readiness(), _V(), _Clock()
        self.script, self.events = list(script), []

    def event(self, kind, **kw):
        self.events.append((kind, kw))

    def wait_for(self, pred, what, vehicle_s=None, reply_s=None):
        while not pred():
            if not self.script or self.clock.t > vehicle_s:
                raise ap.FlightError(f"timed out waiting for {what}")
            self.clock.t += 1.0
            self.script.pop(0)(self)


def test_not_ready_until_prearm_bit_and_position():
    r, v = Readiness(), _V()
    assert "no SYS_STATUS yet" in r.missing(v)
    r.on_sys_status(_Status(PREARM, 0))
    assert any("pre-arm" in m for m in r.missing(v))
    r.on_sys_status(_Status(PREARM, PREARM))
    assert r.missing(v) == ["no local position (LOCAL_POSITION_NED)"]
    v.pos = (0.0, 0.0, 0.0)
    assert r.missing(v) == []
    r2 = Readiness()
    r2.on_sys_status(_Status(mavlink.MAV_SYS_STATUS_SENSOR_GPS, 0))  # no pre-arm bit reported at all
    assert r2.missing(v) == []


def test_wait_arms_only_after_ready():
    def prearm(c):
        c.readiness.on_sys_status(_Status(PREARM, PREARM))

    def position(c):
        c.v.pos = (0.0, 0.0, 0.0)

    def not_yet(c):
        c.readiness.on_sys_status(_Status(PREARM, 0))

    comp = _Comp([not_yet, not_yet, not_yet, prearm, position])
    took = wait_until_ready(comp, 60.0)
    assert took == pytest.approx(5.0)
    assert [k for k, _ in comp.events] == ["waiting_for_readiness", "ready_to_arm"]


def test_timeout_names_what_was_missing_and_the_autopilots_words():
    def text(c):
        c.readiness.on_sys_status(_Status(PREARM, 0))
        c.readiness.on_text("Preflight: GPS Vertical Pos Drift too high")

    comp = _Comp([text] * 10)
    with pytest.raises(ap.FlightError) as e:
        wait_until_ready(comp, 5.0)
    msg = str(e.value)
    assert "within 5 vehicle s" in msg and "pre-arm checks not passing" in msg
    assert "GPS Vertical Pos Drift too high" in msg and "LOCAL_POSITION_NED" in msg
