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
    """A pilot's parameter plumbing (companion.pilot: ``write_param``, ``read_params``) over a
    scripted autopilot: PARAM_SET stores (through ``transform``) what it knows, unknown names get no
    answer at all."""

    def __init__(self, flavour, values, transform=lambda name, v: v):
        self.m = load_mission("mission_configs/scenario-1.yaml")
        self.v = SimpleNamespace(sysid=1, compid=1, flavour=flavour)
        self.values, self.transform, self.events = dict(values), transform, []

    def write_param(self, name, value, ptype=mavlink.MAV_PARAM_TYPE_REAL32):
        if name not in self.values:
            return None
        self.values[name] = self.transform(name, value)
        return self.values[name]

    def read_params(self, names, timeout_s=None):
        return {n: self.values.get(n) for n in names}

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
