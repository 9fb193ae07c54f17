"""The emulator's battery integration against the model (docs/model.md), with no network."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.core import grid
from companion.core.mission import load_mission
from companion.core.power import received_power_w
from sim.model import reference as model
from sim.standins.ruav_emulator import BatteryIntegrator, initial_batteries_from_seed, ruav_positions_ned

MISSION = Path(__file__).resolve().parents[1] / "mission_configs" / "scenario-1.yaml"


@pytest.fixture(scope="module")
def mission():
    return load_mission(MISSION)


def test_ruav_positions_are_cell_centres_at_ruav_altitude(mission):
    pos = ruav_positions_ned(mission)
    for i, cell in enumerate(mission.ruav_cell_indices):
        x, y, z = grid.cell_setpoint_ned(mission, cell)
        assert pos[i].tolist() == [x, y, -mission.deployment.ruav_altitude_m]
        assert z - pos[i][2] == pytest.approx(-mission.radio.separation_m)


def test_hover_over_an_ruav_harvests_friis_power(mission):
    b0 = [90.0, 80.0, 70.0]
    it = BatteryIntegrator(mission, b0)
    sp = grid.cell_setpoint_ned(mission, mission.ruav_cell_indices[0])
    n_s = 600.0
    for k in range(20 * int(n_s) + 1):  # 20 Hz vehicle time
        it.add_sample(100.0 + k / 20.0, sp)
        if k == 0:
            it.start(100.0)
    pr = received_power_w(mission, np.array([mission.radio.separation_m]))[0]
    pc = mission.battery.consumption_w
    r0 = it.ruavs[0]
    assert r0.harvested_wh == pytest.approx(pr * n_s / 3600.0, rel=1e-9)
    assert r0.battery_wh == pytest.approx(b0[0] - (pc - pr) * n_s / 3600.0, rel=1e-9)
    # The others are far away: they harvest the tiny Friis power of their own distance.
    d1 = float(np.linalg.norm(np.array(sp) - ruav_positions_ned(mission)[1]))
    assert it.ruavs[1].harvested_wh == pytest.approx(received_power_w(mission, d1) * n_s / 3600.0, rel=1e-9)
    assert it.ruavs[1].harvested_wh < 0.01 * r0.harvested_wh


def test_no_drain_before_the_episode_start(mission):
    it = BatteryIntegrator(mission, [90.0, 80.0, 70.0])
    for k in range(100):
        it.add_sample(k * 0.1, (0.0, 0.0, -11.0))
    assert [r.battery_wh for r in it.ruavs] == [90.0, 80.0, 70.0]
    assert not it.started


def test_a_late_start_integrates_from_t0(mission):
    """EP_START arrives after samples past t0 came in: the drain still starts at t0 exactly."""
    sp = grid.cell_setpoint_ned(mission, 4)
    early = BatteryIntegrator(mission, [90.0, 80.0, 70.0])
    late = BatteryIntegrator(mission, [90.0, 80.0, 70.0])
    early.start(5.0)
    for k in range(401):
        t = k * 0.05
        early.add_sample(t, sp)
        late.add_sample(t, sp)
        if t == 12.0:
            late.start(5.0)
    for a, b in zip(early.ruavs, late.ruavs):
        assert a.battery_wh == pytest.approx(b.battery_wh, abs=1e-12)
        assert a.battery_wh == pytest.approx(a.initial_wh - 15.0 * (50.0 - received_power_w(
            mission, np.linalg.norm(np.array(sp) - np.array(a.position_ned)))) / 3600.0, rel=1e-9)


def test_leaving_at_the_interpolated_crossing(mission):
    it = BatteryIntegrator(mission, [20.5, 21.0, 90.0])
    sp = grid.cell_setpoint_ned(mission, mission.ruav_cell_indices[0])
    it.start(0.0)
    for k in range(2001):
        it.add_sample(k * 0.1, sp)
    pc = mission.battery.consumption_w
    pr0 = received_power_w(mission, mission.radio.separation_m)
    r0 = it.ruavs[0]
    assert not r0.live
    assert r0.flying_time_s == pytest.approx(0.5 / (pc - pr0) * 3600.0, rel=1e-9)
    assert r0.harvested_wh == pytest.approx(pr0 * r0.flying_time_s / 3600.0, rel=1e-9)
    assert r0.battery_wh == mission.battery.reserve_wh
    assert not it.ruavs[1].live and it.ruavs[2].live


def test_a_teleporting_charger_reproduces_the_model_episode(mission):
    """Fed the model's own trajectory (jump at each step start), the emulator gives the model's numbers."""
    m = model.model_arrays(mission)
    rng = np.random.default_rng(7)
    state = model.random_initial_state(m, rng)
    it = BatteryIntegrator(mission, state.battery_wh)
    it.start(0.0)
    total_h = np.zeros(m.n_ruavs)
    cell = state.cell
    while not state.done:
        mask = model.available(m, state.cell)
        a = int(rng.choice(np.flatnonzero(mask)))
        t_start = state.t_s
        res = model.step(m, state, a)
        total_h += res.harvested_wh
        cell = res.cell
        sp = grid.cell_setpoint_ned(mission, cell)
        it.add_sample(t_start + 1e-9, sp)  # the jump itself takes 1 ns
        for k in range(1, 21):
            it.add_sample(t_start + k * 1.0, sp)
    for i, r in enumerate(it.ruavs):
        assert r.flying_time_s == pytest.approx(state.flying_time_s[i], abs=1e-3)
        assert r.harvested_wh == pytest.approx(total_h[i], rel=1e-6, abs=1e-9)


def test_seed_gives_the_simulators_initial_conditions(mission):
    from sim.evaluate.charger import sample_conditions

    b, cell = initial_batteries_from_seed(mission, 3)
    c = sample_conditions(mission, 1, 3)
    assert b.tolist() == c.battery_wh[0].tolist() and cell == int(c.start_cell[0])
    lo, hi = mission.battery.init_range_wh
    assert all(lo <= x <= hi for x in b)
    assert initial_batteries_from_seed(mission, 4)[0].tolist() != b.tolist()


def test_battery_at_a_whole_second_inside_the_last_segment(mission):
    it = BatteryIntegrator(mission, [90.0, 80.0, 70.0])
    sp = grid.cell_setpoint_ned(mission, 4)
    it.start(0.0)
    for k in range(11):
        it.add_sample(k * 0.35, sp)  # last segment: 3.15 .. 3.5 s
    pr = received_power_w(mission, np.linalg.norm(np.array(sp) - ruav_positions_ned(mission), axis=1))
    want = [b - (50.0 - p) * 3.2 / 3600.0 for b, p in zip([90.0, 80.0, 70.0], pr)]
    assert it.battery_at(3.2) == pytest.approx(want, rel=1e-12)
    assert it.battery_at(9.0) == [r.battery_wh for r in it.ruavs]  # outside: the latest


def test_power_never_exceeds_the_overhead_maximum(mission):
    """A charger descending through an rUAV's altitude (landing while it still flies) gets no more than overhead."""
    it = BatteryIntegrator(mission, [90.0, 80.0, 70.0])
    x, y, _ = grid.cell_setpoint_ned(mission, mission.ruav_cell_indices[0])
    overhead = it.power_w((x, y, -mission.deployment.ruav_altitude_m - mission.radio.separation_m))[0]
    assert it.power_w((x, y, -mission.deployment.ruav_altitude_m))[0] == pytest.approx(overhead)
    it.start(0.0)
    for k in range(201):  # 20 s descent from 11 m to the ground, right through the rUAV
        it.add_sample(k * 0.1, (x, y, -11.0 + 11.0 * k / 200))
    assert it.ruavs[0].harvested_wh <= overhead * 20.0 / 3600.0 + 1e-12


def test_split_frames_finds_whole_frames_and_flags_junk():
    from companion.framing import split_frames
    from companion.mavlink import mavlink

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav)
    lp = mavlink.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -11.0, 0, 0, 0).pack(mav)
    data = b"\x01\x02junk" + hb + lp + lp[:7]
    out = list(split_frames(data))
    assert [m for m, _ in out] == [None, 0, 32, None]
    assert out[1][1] == hb and out[2][1] == lp
    parser = mavlink.MAVLink(None)
    assert parser.parse_buffer(out[2][1])[0].get_type() == "LOCAL_POSITION_NED"


def test_battery_at_a_past_whole_second_after_a_burst_of_samples(mission):
    """Position samples that arrive in a burst (a busy machine) integrate several segments past the
    whole second a report is stamped with: the report still carries that second's battery."""
    b0 = [90.0, 80.0, 70.0]
    it = BatteryIntegrator(mission, b0)
    sp = grid.cell_setpoint_ned(mission, mission.ruav_cell_indices[0])
    it.add_sample(100.0, sp)
    it.start(100.0)
    for k in range(1, 31):  # 1.5 s of 20 Hz samples at once
        it.add_sample(100.0 + k / 20.0, sp)
    pr = received_power_w(mission, np.array([mission.radio.separation_m]))[0]
    pc = mission.battery.consumption_w
    assert it.battery_at(101.0)[0] == pytest.approx(b0[0] - (pc - pr) * 1.0 / 3600.0, rel=1e-12)
    assert it.battery_at(101.0)[0] > it.ruavs[0].battery_wh  # not the latest (0.5 s later)
    assert it.battery_at(99.0) == [r.battery_wh for r in it.ruavs]  # outside what is kept: the latest
