"""The model (sim/model/reference.py, companion/core/power.py, companion/core/grid.py) against hand-computed values.

Each expected number is worked out here from docs/model.md's formulas with the paper's parameters
(Pt 35 W, Gt = Gr = 25 dBi, f 25 GHz, eta 1, h 1 m, L 10 m, Pc 50 W, T 20 s, R 20 Wh), not
copied from the code's output.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from companion.core import grid
from companion.core.mission import load_mission
from companion.core.power import friis_received_power_w, harvest_power_table, received_power_w
from sim.model import reference as model

ROOT = Path(__file__).resolve().parents[1]
SCEN1 = ROOT / "mission_configs" / "scenario-1.yaml"

# Hand arithmetic, paper parameters:
#   gains 10^(25/10) = 316.2278 each, product 1e5 exactly
#   lambda = 299792458 / 25e9 = 0.01199169832 m, lambda^2 = 1.4380083e-4 m^2
#   (4 pi)^2 = 157.91367
#   Pr(d) = 35 * 1e5 * 1.4380083e-4 / (157.91367 * d^2) = 503.30290 / 157.91367 / d^2 = 3.187203 / d^2 W
PR_AT_1M_W = 35 * 1e5 * (299792458 / 25e9) ** 2 / (4 * math.pi) ** 2
PR_OVERHEAD_W = 3.187203  # d = h = 1 m


@pytest.fixture(scope="module")
def mission():
    return load_mission(SCEN1)


@pytest.fixture(scope="module")
def arrays(mission):
    return model.model_arrays(mission)


def test_friis_overhead_and_one_cell_away():
    assert pytest.approx(PR_OVERHEAD_W, rel=1e-6) == PR_AT_1M_W
    pr1 = friis_received_power_w(1.0, 35.0, 25.0, 25.0, 25e9, 1.0)
    assert float(pr1) == pytest.approx(3.187203, rel=1e-6)
    # one cell east of the rUAV: d^2 = 10^2 + 1^2 = 101 m^2 -> 3.187203 / 101 = 0.0315564 W
    pr10 = friis_received_power_w(math.sqrt(101.0), 35.0, 25.0, 25.0, 25e9, 1.0)
    assert float(pr10) == pytest.approx(0.0315564, rel=1e-5)
    # diagonal neighbour: d^2 = 100 + 100 + 1 = 201 -> 0.0158567 W
    assert float(friis_received_power_w(math.sqrt(201.0), 35.0, 25.0, 25.0, 25e9)) == pytest.approx(0.0158567, rel=1e-5)


def test_friis_scales_with_efficiency_and_power():
    base = float(friis_received_power_w(2.0, 35.0, 25.0, 25.0, 25e9, 1.0))
    # d = 2 m: 3.187203 / 4 = 0.796801 W; half efficiency halves it; 55 W scales by 55/35
    assert base == pytest.approx(0.796801, rel=1e-5)
    assert float(friis_received_power_w(2.0, 35.0, 25.0, 25.0, 25e9, 0.5)) == pytest.approx(0.398400, rel=1e-5)
    pr_w = float(friis_received_power_w(2.0, 55.0, 25.0, 25.0, 25e9, 1.0))
    assert pr_w == pytest.approx(0.796801 * 55 / 35, rel=1e-5)


def test_harvest_table_scenario1(mission):
    table = harvest_power_table(mission)
    assert table.shape == (9, 3)
    # rUAV 0 at (0,0) = cell 0; rUAV 1 at (0,2) = cell 2; rUAV 2 at (2,1) = cell 7
    assert table[0, 0] == pytest.approx(3.187203, rel=1e-6)  # overhead
    assert table[1, 0] == pytest.approx(3.187203 / 101, rel=1e-5)  # one cell east
    assert table[2, 0] == pytest.approx(3.187203 / 401, rel=1e-5)  # two cells east: 400 + 1
    assert table[4, 0] == pytest.approx(3.187203 / 201, rel=1e-5)  # centre: diagonal
    assert table[8, 0] == pytest.approx(3.187203 / 801, rel=1e-5)  # far corner: 400 + 400 + 1
    assert table[7, 2] == pytest.approx(3.187203, rel=1e-6)
    assert float(received_power_w(mission, 1.0)) == pytest.approx(3.187203, rel=1e-6)


def test_one_step_battery_change(arrays):
    # Charger hovers over rUAV 0 (cell 0), batteries 80, 70, 90 Wh.
    s = model.initial_state(arrays, [80.0, 70.0, 90.0], start_cell=0)
    r = model.step(arrays, s, grid.HOVER)
    # rUAV 0: 80 + (3.187203 - 50) * 20 / 3600 = 80 - 46.812797 / 180 = 80 - 0.2600711 = 79.7399289
    assert s.battery_wh[0] == pytest.approx(79.7399289, abs=1e-6)
    # rUAV 1 at cell 2, two cells east: Pr = 3.187203/401 = 0.00794814 W
    #   70 + (0.00794814 - 50) / 180 = 70 - 0.27773363 = 69.72226637
    assert s.battery_wh[1] == pytest.approx(69.7222664, abs=1e-6)
    # rUAV 2 at cell 7 = (2,1): from (0,0) dn = 20, de = 10 -> d^2 = 501, Pr = 0.00636170 W
    #   90 - (50 - 0.0063617) / 180 = 90 - 0.27774244 = 89.72225756
    assert s.battery_wh[2] == pytest.approx(89.7222576, abs=1e-6)
    # harvested: Pr * 20 s / 3600 -> 3.187203/180 = 0.01770668 Wh for rUAV 0
    assert r.harvested_wh[0] == pytest.approx(0.01770668, rel=1e-5)
    # reward = mu * total harvested = 100 * (3.187203 + 0.00794814 + 0.0063617) / 180
    assert r.reward == pytest.approx(100 * (3.187203 + 0.00794814 + 0.0063617) / 180, rel=1e-5)
    assert s.t_s == 20.0 and not r.done and not r.left.any()


def test_battery_capped_at_capacity():
    # A mission where harvest exceeds nothing but battery is at capacity: 100 Wh stays <= 100.
    m = model.model_arrays(load_mission(SCEN1))
    s = model.initial_state(m, [100.0, 100.0, 100.0], 0)
    model.step(m, s, grid.HOVER)
    assert (s.battery_wh <= 100.0).all()


def test_crossing_time_and_leaving(arrays):
    # rUAV 1 (cell 2) at 20.1 Wh, charger at cell 0 (Pr1 = 3.187203/401 = 0.00794814 W): one step would take it
    # to 20.1 - 0.2777336 = 19.82 < 20 -> it leaves at dt = 0.1 / (50 - 0.00794814) * 3600
    #   = 360 / 49.99205186 = 7.2011447 s after the step's start.
    s = model.initial_state(arrays, [80.0, 20.1, 90.0], start_cell=0)
    model.step(arrays, s, grid.HOVER)  # t 0 -> 20, rUAV 1 leaves in this step
    assert not s.live[1]
    assert s.flying_time_s[1] == pytest.approx(7.2011446, rel=1e-6)
    assert s.battery_wh[1] == 20.0


def test_crossing_time_later_step_reward_and_harvest(arrays):
    # Second step: t_step_start = 20 s. rUAV 0 overhead at 20.2 Wh after step 1?
    # Start rUAV 0 at 20.3: step 1 -> 20.3 - 0.2600711 = 20.0399289 (stays);
    # step 2 -> 20.0399289 - 0.2600711 < 20 -> leaves at 20 + 0.0399289/(50 - 3.187203)*3600
    #   = 20 + 143.74400 / 46.812797 = 20 + 3.0706146 = 23.0706146 s.
    s = model.initial_state(arrays, [20.3, 90.0, 90.0], start_cell=0)
    r1 = model.step(arrays, s, grid.HOVER)
    assert s.live[0] and not r1.left.any()
    r2 = model.step(arrays, s, grid.HOVER)
    assert r2.left.tolist() == [True, False, False]
    assert s.flying_time_s[0] == pytest.approx(23.0706146, rel=1e-6)
    # harvested by rUAV 0 only until it left: 3.187203 W * 3.0706146 s / 3600 = 0.00271852 Wh
    assert r2.harvested_wh[0] == pytest.approx(0.00271852, rel=1e-4)
    # reward includes nu = -50 for the one rUAV that left in this step
    expected = 100 * r2.harvested_wh.sum() - 50
    assert r2.reward == pytest.approx(expected, rel=1e-12)
    # the next step: the gone rUAV neither consumes nor harvests, no second -50
    r3 = model.step(arrays, s, grid.HOVER)
    assert r3.harvested_wh[0] == 0.0 and not r3.left[0] and s.battery_wh[0] == 20.0
    assert r3.reward > 0


def test_no_charge_flying_time(arrays):
    # (80 - 20) Wh / 50 W = 1.2 h = 72 min = 4320 s
    assert model.no_charge_flying_time_s(arrays, [80.0])[0] == pytest.approx(4320.0)


def test_state_index_hand_values():
    # cell 4, levels [4, 0, 2], 5 levels: 4*125 + 4*25 + 0*5 + 2 = 602
    assert grid.state_index(4, [4, 0, 2], 5) == 602
    # cell 8, all levels 4: 8*125 + 4*25 + 4*5 + 4 = 1124 = last of 1125 states
    assert grid.state_index(8, [4, 4, 4], 5) == 1124
    assert grid.state_index(0, [0, 0, 0], 5) == 0
    # 5x5 grid, 4 rUAVs: cell 24, levels [1,2,3,4]: 24*625 + 1*125 + 2*25 + 3*5 + 4 = 15194
    assert grid.state_index(24, [1, 2, 3, 4], 5) == 15194
    assert grid.decode_state(602, 3, 5) == (4, [4, 0, 2])
    assert grid.n_states(9, 3, 5) == 1125


def test_observe_through_model(arrays):
    # batteries 80, 70, 90 -> levels floor(80/20)=4, floor(70/20)=3, floor(90/20)=4; cell 4
    # s = 4*125 + 4*25 + 3*5 + 4 = 619
    s = model.initial_state(arrays, [80.0, 70.0, 90.0], start_cell=4)
    assert model.observe(arrays, s) == 619
    s.live[2] = False  # gone -> level 0: 4*125 + 4*25 + 3*5 + 0 = 615
    assert model.observe(arrays, s) == 615


def test_available_actions_corner_and_edge(arrays):
    # a = 3*(dr+1) + (dc+1); rows grow north (dr=+1 is north), columns east.
    def avail(cell):
        return set(np.flatnonzero(model.available(arrays, cell)).tolist())

    # south-west corner (0,0): dr, dc in {0, 1} -> 3*1+1=4, 3*1+2=5, 3*2+1=7, 3*2+2=8
    assert avail(0) == {4, 5, 7, 8}
    # north-east corner (2,2): dr, dc in {-1, 0} -> 0, 1, 3, 4
    assert avail(8) == {0, 1, 3, 4}
    # south edge (0,1): dr in {0,1}, dc any -> 3,4,5,6,7,8
    assert avail(1) == {3, 4, 5, 6, 7, 8}
    # west edge (1,0): dc in {0,1}, dr any -> 1,2,4,5,7,8
    assert avail(3) == {1, 2, 4, 5, 7, 8}
    assert avail(4) == set(range(9))
    # the model refuses an unavailable move
    s = model.initial_state(arrays, [80.0, 70.0, 90.0], start_cell=0)
    with pytest.raises(ValueError, match="unavailable"):
        model.step(arrays, s, 0)
    # action 7 (dr=+1, N) from cell 0 reaches (1,0) = cell 3; action 5 (E) reaches cell 1
    assert grid.apply_action(0, 7, 3, 3) == 3 and grid.apply_action(0, 5, 3, 3) == 1
    assert grid.action_mask(0, 3, 3).dtype == np.int8


def test_greedy_tie_rule():
    full = np.ones(9, dtype=np.int8)
    assert grid.greedy_action(np.zeros(9), full) == grid.HOVER  # all tied -> hover
    q = np.zeros(9)
    q[[2, 6]] = 1.0
    assert grid.greedy_action(q, full) == 2  # tie without hover -> lowest index
    q = np.zeros(9)
    q[[1, 4, 7]] = 5.0
    assert grid.greedy_action(q, full) == 4  # hover among the best -> hover
    # masked: the best action overall (0) is unavailable in the corner cell 0
    q = np.array([9.0, 0, 0, 0, -1.0, 0, 0, 0, 0])
    mask = grid.action_mask(0, 3, 3)  # {4,5,7,8}
    assert grid.greedy_action(q, mask) == 5  # 5, 7, 8 tie at 0 > hover's -1 -> lowest = 5
    q = np.full(9, -3.0)
    assert grid.greedy_action(q, mask) == 4


@pytest.mark.parametrize("battery_wh, live, level", [
    (100.0, True, 4),   # floor(100/20) = 5 -> capped at levels-1 = 4
    (99.99, True, 4),
    (80.0, True, 4),    # exactly on a boundary: floor(4.0) = 4
    (79.999, True, 3),
    (60.0, True, 3),
    (40.0, True, 2),
    (39.999, True, 1),
    (20.0, True, 1),    # the reserve itself is level 1 while still live
    (19.999, True, 0),
    (0.0, True, 0),
    (90.0, False, 0),   # gone -> 0 whatever its battery
])
def test_battery_level_edges(battery_wh, live, level):
    assert grid.battery_level(battery_wh, 100.0, 5, live) == level


def test_oracle_heads_for_fullest_live_ruav(arrays):
    # batteries 80, 70, 90 -> target rUAV 2 at cell 7 = (2,1); from cell 0 (0,0): dr=+1, dc=+1 -> a = 8
    s = model.initial_state(arrays, [80.0, 70.0, 90.0], start_cell=0)
    assert model.oracle_action(arrays, s) == 8
    s.cell = 7
    assert model.oracle_action(arrays, s) == grid.HOVER
