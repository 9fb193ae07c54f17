"""Today's single-charger flights stay what they were: the shipped scenarios 1-3, both flavours, two
seeds each, in lockstep, give the recorded decisions, setpoints and flying times value for value
(tests/fixtures/flights/, written by ``python tests/flight_record.py``; tests/flight_record.py says
what is recorded). A change that means to alter the flights re-records the fixtures in the same
commit and says so."""

from __future__ import annotations

import json

import pytest
from demo_guard import one_demo_at_a_time, shared_lock_path
from flight_record import FLAVOURS, SCENARIOS, SEEDS, fixture_path, fly, record

pytestmark = pytest.mark.xdist_group("e2e-accuracy")  # one demo at a time (tests/demo_guard.py)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("flavour", FLAVOURS)
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_flight_matches_its_recording(scenario, flavour, seed, tmp_path, tmp_path_factory, request):
    want = json.loads(fixture_path(scenario, flavour, seed).read_text())
    with one_demo_at_a_time(shared_lock_path(tmp_path_factory), request.node.nodeid):
        got = record(fly(tmp_path, scenario, flavour, seed))
    assert got["decisions"] == want["decisions"]
    assert got["setpoint_runs"] == want["setpoint_runs"]
    assert (got["setpoint_count"], got["setpoint_sha256"]) == (want["setpoint_count"], want["setpoint_sha256"])
    assert got["flying_time_min"] == want["flying_time_min"]
    assert got == want
