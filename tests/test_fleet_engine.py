"""The engine's general loop (``run_episode``): bit-identical to its one-charger fast path for one
charger over static rUAVs (evaluation and training), the same as its plain-Python twin
(``sim.model.fleet_reference``) for fleets and moving rUAVs, and the fleet rules of docs/model.md."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from engine_missions import MISSIONS

from companion.core import grid
from companion.core.mission import load_mission
from sim.engine import kernels as engine
from sim.evaluate import charger as evaluate
from sim.evaluate.fleet import FleetResult, compare_fleet, evaluate_fleet, sample_fleet_conditions
from sim.learn import joint_tabular as tabular
from sim.learn import qlearning as train
from sim.model import fleet_reference as ref
from sim.model import reference as model
from sim.model.fleet_episode import record_episode, run_actions
from sim.model.reference import model_arrays

# One worker runs every fleet test: the fleet kernels then compile once per test run, not once per
# worker (numba's compile dominates these tests' time in a fresh clone).
pytestmark = pytest.mark.xdist_group("fleet-kernels")

ROOT = Path(__file__).resolve().parents[1]
FLEETS = ("fleet-2x6", "mobile-5x5", "pair-3x3-dropout", "city-10x10")


def _mission(name):
    return load_mission(ROOT / "mission_configs" / f"{name}.yaml")


@pytest.mark.parametrize("name", list(MISSIONS))
def test_one_charger_static_fast_path_is_bit_identical_to_the_general_loop(name):
    """sim.evaluate.charger runs the fast path, sim.evaluate.fleet run_episode: the same numbers, every policy."""
    mission = MISSIONS[name]()
    cond = evaluate.sample_conditions(mission, 300, 5)
    fc = sample_fleet_conditions(mission, 300, 5)
    np.testing.assert_array_equal(cond.battery_wh, fc.battery_wh)
    np.testing.assert_array_equal(cond.start_cell, fc.start_cells[:, 0])
    q = train.train(mission, "decay", seed=1, episodes=400).q
    for today, fleet in (("random", "random"), ("static", "static"), ("oracle", "most-battery-first"), (q, q),
                         ("no-charge", "no-charge")):
        a = evaluate.evaluate(mission, today, cond, seed=3)
        b = evaluate_fleet(mission, fleet, fc, seed=3)
        np.testing.assert_array_equal(a.flying_time_min, b.flying_time_min)
        np.testing.assert_array_equal(a.harvested_wh, b.harvested_wh)


@pytest.mark.parametrize("name", list(MISSIONS))
@pytest.mark.parametrize("protocol", ["paper", "decay"])
def test_one_charger_fast_path_trains_the_general_kernels_table(name, protocol):
    """sim.learn.qlearning runs the engine's one-charger fast path, the joint learner run_episode: the same Q-table."""
    mission = MISSIONS[name]()
    fast = train.train(mission, protocol, seed=2, episodes=300)
    general = tabular.train_table(mission, protocol, seed=2, episodes=300)
    assert fast.steps == general.steps
    np.testing.assert_array_equal(fast.q, general.q)
    np.testing.assert_array_equal(fast.episode_flying_time_min, general.episode_flying_time_min)


@pytest.mark.parametrize("name", FLEETS)
def test_engine_matches_plain_python_twin(name):
    mission = _mission(name)
    fa = model_arrays(mission)
    cond = sample_fleet_conditions(mission, 3 if name == "city-10x10" else 6, 1)
    for e in range(cond.n_episodes):
        b0, c0, key = cond.battery_wh[e], cond.start_cells[e], int(cond.keys[e])
        rec = record_episode(fa, engine.KIND_RANDOM, np.zeros((1, 1)), b0, c0, key, np.random.default_rng(e))
        s = ref.initial_state(fa, b0, c0, key)
        for t, ja in enumerate(rec["joint_action"]):
            r = ref.step(fa, s, int(ja))
            np.testing.assert_array_equal(s.charger_cells, rec["charger_cells"][t])
            np.testing.assert_array_equal(s.ruav_cells, rec["ruav_cells"][t])
            np.testing.assert_array_equal(s.battery_wh, rec["battery_wh"][t])
            assert r.reward == rec["reward"][t]
            assert r.harvested_wh.sum() == pytest.approx(rec["harvested_wh"][t], abs=1e-12)
        assert s.done
        np.testing.assert_array_equal(s.flying_time_s / 60.0, rec["flying_time_min"])


def test_joint_move_rule_shared_cells_and_swaps_unavailable():
    fa = model_arrays(_mission("fleet-2x6"))
    b0 = [80.0] * 6
    east, west = 5, 3
    with pytest.raises(ValueError, match="unavailable"):  # (0,0) -> (0,1) onto the other charger's new cell
        run_actions(fa, b0, [0, 2], [ref.joint_action([east, west])])
    with pytest.raises(ValueError, match="unavailable"):  # swap (0,0) <-> (0,1)
        run_actions(fa, b0, [0, 1], [ref.joint_action([east, west])])
    with pytest.raises(ValueError, match="unavailable"):  # onto a hovering charger's cell
        run_actions(fa, b0, [0, 1], [ref.joint_action([east, grid.HOVER])])
    ok = run_actions(fa, b0, [0, 1], [ref.joint_action([grid.HOVER, east])])  # following is fine
    assert ok["charger_cells"][0].tolist() == [0, 2]
    # The random policy only ever takes available joint moves: never a shared cell.
    rec = record_episode(fa, engine.KIND_RANDOM, np.zeros((1, 1)), b0, [0, 1], 0, np.random.default_rng(0))
    assert (rec["charger_cells"][:, 0] != rec["charger_cells"][:, 1]).all()
    avail = ref.available_moves(fa, np.array([0, 1]), np.zeros(2, dtype=bool))
    assert not avail[ref.joint_action([east, west])] and avail[ref.joint_action([grid.HOVER, grid.HOVER])]


def test_summed_power_of_two_chargers():
    mission = _mission("pair-3x3-dropout")
    fa = model_arrays(dataclasses.replace(mission, chargers=dataclasses.replace(mission.chargers,
                                                                                  dropout_steps=None)))
    b0 = np.array([80.0, 80.0, 80.0])
    out = run_actions(fa, b0, [0, 1], [ref.joint_action([grid.HOVER, grid.HOVER])])
    pw = fa.pair_w
    for i, q in enumerate(fa.ruav_cells):
        pr = 0.0 + pw[0, q] + pw[1, q]
        assert out["battery_wh"][0, i] == b0[i] + (pr - 50.0) * 20.0 / 3600.0
    assert pw[0, 0] == pytest.approx(3.187203, abs=1e-6)  # overhead, docs/model.md's paper figure


def test_dropout_stops_power_and_blocks_cell():
    fa = model_arrays(_mission("pair-3x3-dropout"))
    assert fa.dropout_step.tolist() == [model.NEVER, 90]
    b0 = [95.0, 95.0, 95.0]
    rec = record_episode(fa, engine.KIND_RANDOM, np.zeros((1, 1)), b0, [0, 8], 0, np.random.default_rng(4))
    c1 = rec["charger_cells"][:, 1]
    assert (c1[90:] == c1[89]).all()  # hovers from its drop-out on
    assert (rec["charger_cells"][90:, 0] != c1[89]).all()  # its cell stays blocked
    s = ref.initial_state(fa, b0, [0, 8])
    for ja in rec["joint_action"][:90]:
        ref.step(fa, s, int(ja))
    drop = ref.dropped(fa, s)
    assert drop.tolist() == [False, True]
    masks = ref.charger_masks(fa, s.charger_cells, drop)
    assert masks[1].tolist() == [0, 0, 0, 0, 1, 0, 0, 0, 0]
    before = s.battery_wh.copy()
    ref.step(fa, s, int(rec["joint_action"][90]))
    for i in range(3):  # only charger 0's power
        pr = 0.0 + fa.pair_w[s.charger_cells[0], s.ruav_cells[i]]
        assert s.battery_wh[i] == before[i] + (pr - 50.0) * 20.0 / 3600.0


def test_paths_and_random_walks():
    mission = _mission("mobile-5x5")
    fa = model_arrays(mission)
    b0 = [99.0, 99.0, 99.0, 99.0]
    recs = [record_episode(fa, kind, np.zeros((1, 1)), b0, [12], 77, np.random.default_rng(1))
            for kind in (engine.KIND_RANDOM, engine.KIND_STATIC, engine.KIND_MOST_FIRST)]
    path0 = [r * 5 + c for r, c in mission.mobility(0).path]
    path1 = [r * 5 + c for r, c in mission.mobility(1).path]
    rec = recs[0]
    steps = min(len(r["ruav_cells"]) for r in recs)
    for t in range(steps):
        assert rec["ruav_cells"][t, 0] == path0[(t // 3) % 6]
        assert rec["ruav_cells"][t, 1] == path1[(t // 5) % 4]
        assert rec["ruav_cells"][t, 3] == 20  # static
    assert rec["ruav_cells"][2, 0] == 0 and rec["ruav_cells"][3, 0] == 1  # the first move comes at step `every`
    walk = rec["ruav_cells"][:steps, 2]
    assert len(set(walk.tolist())) > 1  # it walks
    rows, cols = walk // 5, walk % 5
    assert (np.maximum(np.abs(np.diff(rows)), np.abs(np.diff(cols))) <= 1).all()  # one neighbour at a time
    # the walk comes from the episode's stream: the same under every policy
    for other in recs[1:]:
        np.testing.assert_array_equal(other["ruav_cells"][:steps, 2], walk)
    other_key = record_episode(fa, engine.KIND_STATIC, np.zeros((1, 1)), b0, [12], 78, np.random.default_rng(1))
    assert not np.array_equal(other_key["ruav_cells"][:steps, 2], walk)


def test_walk_never_enters_an_occupied_cell():
    mission = _mission("mobile-5x5")
    fa = model_arrays(mission)
    fa = dataclasses.replace(fa, walk_p=np.array([0.0, 0.0, 1.0, 0.0]))  # walks every step
    for key in range(20):
        rec = record_episode(fa, engine.KIND_STATIC, np.zeros((1, 1)), [99.0] * 4, [12], key, np.random.default_rng(0))
        rc = rec["ruav_cells"]
        live = rec["battery_wh"] > 20.0  # at the step's end; a gone rUAV neither moves nor blocks
        moved = np.flatnonzero(np.diff(rc[:, 2]) != 0) + 1
        assert moved.size > 10
        for t in moved:  # a walk move never enters a live rUAV's cell (paths may: they always move)
            others = [rc[t, o] for o in (0, 1, 3) if live[t - 1, o]]
            assert rc[t, 2] not in others


def test_baselines_rules():
    s1 = load_mission(ROOT / "mission_configs" / "scenario-1.yaml")
    fa = model_arrays(s1)
    assert fa.static_cells.tolist() == [4] and fa.best_static_cells.tolist() == [0]  # over an rUAV (docs/model.md)
    fleet = model_arrays(_mission("fleet-2x6"))
    assert fleet.static_cells.tolist() == fleet.best_static_cells.tolist()  # no static_cells listed
    summed = fleet.pair_w[:, fleet.ruav_cells].sum(axis=1)
    assert set(fleet.best_static_cells.tolist()) == set(np.argsort(-summed, kind="stable")[:2].tolist())
    # tours: the groups cover every rUAV once
    members = sorted(x for row in fleet.tour.tolist() for x in row if x >= 0)
    assert members == list(range(6))
    # lowest-battery-first with K = 2: charger 0 heads for the emptiest rUAV, charger 1 the next
    rec = record_episode(fleet, engine.KIND_LOWEST_FIRST, np.zeros((1, 1)), [90, 61, 95, 62, 97, 99], [5, 10], 0,
                         np.random.default_rng(0))
    assert rec["charger_cells"][3, 0] == fleet.ruav_cells[1] and rec["charger_cells"][3, 1] == fleet.ruav_cells[3]
    # tour hovers `dwell` steps over each rUAV of its group
    tour = record_episode(fleet, engine.KIND_TOUR, np.zeros((1, 1)), [99.0] * 6, [0, 13], 0, np.random.default_rng(0))
    c0 = tour["charger_cells"][:40, 0].tolist()
    visited = [c for c in fleet.ruav_cells[fleet.tour[0, : fleet.tour_len[0]]].tolist() if c in c0]
    assert len(visited) == fleet.tour_len[0]
    assert c0[:5] == [0] * 5  # starts over rUAV 0 at (0,0): 5 steps there
    assert c0[5] != 0


def test_fleet_conditions_and_metrics():
    mission = _mission("city-10x10")
    cond = sample_fleet_conditions(mission, 500, 2)
    assert cond.start_cells.shape == (500, 3)
    assert all(len(set(row)) == 3 for row in cond.start_cells.tolist())
    again = sample_fleet_conditions(mission, 500, 2)
    np.testing.assert_array_equal(cond.keys, again.keys)
    r = FleetResult(np.array([[60.0, 60.0], [30.0, 90.0]]), np.array([1.0, 2.0]), np.array([1, 1]))
    np.testing.assert_allclose(r.metric("jain"), [1.0, 120.0**2 / (2 * (30.0**2 + 90.0**2))])
    np.testing.assert_array_equal(r.metric("min_min"), [60.0, 30.0])


def test_compare_fleet_reports_every_metric_paired():
    mission = _mission("fleet-2x6")
    cond = sample_fleet_conditions(mission, 400, 0)
    res = compare_fleet(mission, {"random": "random", "most-battery-first": "most-battery-first",
                                  "no-charge": "no-charge"}, cond)
    assert set(res["policies"]["random"]) >= {"mean_min", "min_min", "jain", "harvested_wh"}
    pair = next(p for p in res["paired"] if p["a"] == "most-battery-first" and p["b"] == "no-charge")
    assert pair["verdict"] == "most-battery-first better"
    for m in ("mean_min", "min_min", "jain", "harvested_wh"):
        assert np.isfinite(pair[m]["se"]) and pair[m]["se"] > 0
    assert res["policies"]["no-charge"]["harvested_wh"]["mean"] == 0.0
