"""companion/speed_limits.py: the mission's speed/acceleration limits are written to the autopilot
and read back; an autopilot that does not take them is refused, naming the values found."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from companion import autopilot as ap
from companion import speed_limits
from companion.core.mission import load_mission
from companion.mavlink import mavlink


class FakeAutopilot:
    """A Companion's param plumbing over a scripted autopilot: PARAM_SET stores (through
    ``transform``), PARAM_REQUEST_READ answers, the answer arrives during wait_for."""

    def __init__(self, flavour, values, transform=lambda name, v: v):
        self.m = load_mission("mission_configs/scenario-1.yaml")
        self.v = SimpleNamespace(sysid=1, compid=1, flavour=flavour, params={}, param_types={})
        self.values, self.transform, self.events, self._due = dict(values), transform, [], []

    def _send_ap(self, msg):
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
        name = name.rstrip("\0")
        if msg.get_type() == "PARAM_SET" and name in self.values:  # unknown names: no answer at all
            self.values[name] = self.transform(name, msg.param_value)
        if name in self.values:
            self._due.append(name)

    def wait_for(self, pred, what, vehicle_s=None, reply_s=None):
        for name in self._due:
            self.v.params[name] = self.values[name]
            self.v.param_types[name] = mavlink.MAV_PARAM_TYPE_REAL32
        self._due = []
        if not pred():
            raise ap.FlightError(f"timed out waiting for {what}")

    def event(self, kind, **kw):
        self.events.append((kind, kw))


@pytest.mark.parametrize("flavour,defaults,expect", [
    ("px4", {"MPC_XY_VEL_MAX": 12.0, "MPC_ACC_HOR_MAX": 5.0}, {"MPC_XY_VEL_MAX": 12.0, "MPC_ACC_HOR_MAX": 8.0}),
    ("ardupilot", {"WPNAV_SPEED": 1000.0, "WPNAV_ACCEL": 250.0}, {"WPNAV_SPEED": 1200.0, "WPNAV_ACCEL": 800.0}),
])
def test_limits_written_and_read_back(flavour, defaults, expect):
    fake = FakeAutopilot(flavour, defaults)
    found = speed_limits.apply(fake)
    assert found == pytest.approx(expect)
    assert fake.values == pytest.approx(expect)
    assert fake.events[-1][0] == "limits_set"


def test_refused_with_the_values_found_when_the_autopilot_clamps():
    # an autopilot that clamps WPNAV_ACCEL to its own range (50-500 cm/s/s)
    fake = FakeAutopilot("ardupilot", {"WPNAV_SPEED": 1000.0, "WPNAV_ACCEL": 250.0},
                         transform=lambda n, v: min(v, 500.0) if n == "WPNAV_ACCEL" else v)
    with pytest.raises(ap.FlightError) as e:
        speed_limits.apply(fake)
    msg = str(e.value)
    assert "WPNAV_ACCEL = 500 (mission: 800)" in msg and "WPNAV_SPEED" not in msg and "not flying" in msg


def test_refused_when_the_parameter_does_not_exist():
    fake = FakeAutopilot("px4", {"MPC_XY_VEL_MAX": 12.0})  # no MPC_ACC_HOR_MAX on this build
    with pytest.raises(ap.FlightError, match="MPC_ACC_HOR_MAX = no answer"):
        speed_limits.apply(fake)
