"""The compiled engine against the plain-Python twin (sim/model/reference.py) for one charger over static rUAVs:
its general loop step by step (a replayed action sequence), its fast path per policy (sim.evaluate.charger)."""

from __future__ import annotations

import numpy as np
import pytest
from engine_missions import MISSIONS

from companion.core import grid
from sim.evaluate.charger import Conditions, evaluate
from sim.model import reference as model
from sim.model.fleet_episode import run_actions


def twin_episode(m: model.ModelArrays, battery, start_cell, choose):
    """Run the twin with ``choose(state, episode_state) -> action``; per-step records."""
    s = model.initial_state(m, battery, start_cell)
    rec = {"cell": [], "battery": [], "harvested": [], "reward": [], "action": []}
    while not s.done:
        a = choose(model.observe(m, s), s)
        r = model.step(m, s, a)
        rec["action"].append(a)
        rec["cell"].append(r.cell)
        rec["battery"].append(s.battery_wh.copy())
        rec["harvested"].append(r.harvested_wh.sum())
        rec["reward"].append(r.reward)
    return rec, s.flying_time_s / 60.0


@pytest.mark.parametrize("name", list(MISSIONS))
def test_same_actions_same_batteries_rewards_flying_times(name):
    mission = MISSIONS[name]()
    m = model.model_arrays(mission)
    rng = np.random.default_rng(7)
    for _ in range(20):
        st = model.random_initial_state(m, rng)
        b0, c0 = st.battery_wh.copy(), st.cell

        def pick(_state, s):
            return int(rng.choice(np.flatnonzero(model.available(m, s.cell))))

        rec, ft = twin_episode(m, b0, c0, pick)
        out = run_actions(m, b0, [c0], rec["action"])
        assert out["steps"] == len(rec["action"])  # ends on the same step
        np.testing.assert_array_equal(out["joint_action"], rec["action"])
        np.testing.assert_array_equal(out["charger_cells"][:, 0], rec["cell"])
        np.testing.assert_array_equal(out["battery_wh"], np.array(rec["battery"]))
        np.testing.assert_array_equal(out["harvested_wh"], rec["harvested"])
        np.testing.assert_array_equal(out["reward"], rec["reward"])
        np.testing.assert_array_equal(out["flying_time_min"], ft)


def test_unavailable_action_is_refused():
    mission = MISSIONS["scenario-1"]()
    with pytest.raises(ValueError, match="unavailable"):
        run_actions(model.model_arrays(mission), [80.0, 80.0, 80.0], [0], [grid.HOVER, 0])  # SW from corner 0


def _conditions(mission, n, seed):
    m = model.model_arrays(mission)
    rng = np.random.default_rng(seed)
    states = [model.random_initial_state(m, rng) for _ in range(n)]
    return Conditions(np.array([s.battery_wh for s in states]), np.array([s.cell for s in states], dtype=np.int64))


@pytest.mark.parametrize("name", list(MISSIONS))
def test_batch_policies_match_twin(name):
    mission = MISSIONS[name]()
    m = model.model_arrays(mission)
    cond = _conditions(mission, 15, 3)
    q = np.random.default_rng(1).normal(size=(mission.n_states, 9))
    q[::7] = 0.0  # all-tie rows: hover wins
    masks = (m.next_cell >= 0).astype(np.int8)
    choosers = {
        "static": lambda s_idx, s: grid.HOVER,
        "oracle": lambda s_idx, s: model.oracle_action(m, s),
        "greedy": lambda s_idx, s: grid.greedy_action(q[s_idx], masks[s.cell]),
    }
    for pol, choose in choosers.items():
        res = evaluate(mission, q if pol == "greedy" else pol, cond)
        for e in range(cond.n_episodes):
            start = m.centre_cell if pol == "static" else int(cond.start_cell[e])
            rec, ft = twin_episode(m, cond.battery_wh[e], start, choose)
            np.testing.assert_array_equal(res.flying_time_min[e], ft, err_msg=pol)
            assert res.harvested_wh[e] == pytest.approx(sum(rec["harvested"]), rel=1e-12)


def test_random_policy_matches_twin_with_same_stream():
    mission = MISSIONS["grid-5x5-4"]()
    m = model.model_arrays(mission)
    cond = _conditions(mission, 10, 4)
    res = evaluate(mission, "random", cond, seed=5)
    from sim.learn.qlearning import STREAM_RANDOM_POLICY, stream

    rng = stream(5, STREAM_RANDOM_POLICY)

    def pick(_s_idx, s):  # the engine's rule: one uniform per step, floor(u * k) among available actions
        acts = np.flatnonzero(m.next_cell[s.cell] >= 0)
        return int(acts[min(int(rng.random() * acts.size), acts.size - 1)])

    for e in range(cond.n_episodes):
        _, ft = twin_episode(m, cond.battery_wh[e], int(cond.start_cell[e]), pick)
        np.testing.assert_array_equal(res.flying_time_min[e], ft)


def test_no_charge_closed_form():
    mission = MISSIONS["scenario-1"]()
    cond = Conditions(np.array([[60.0, 80.0, 100.0]]), np.array([4]))
    res = evaluate(mission, "no-charge", cond)
    np.testing.assert_allclose(res.flying_time_min[0], [48.0, 72.0, 96.0])  # (B0 - 20 Wh) / 50 W
    assert res.harvested_wh[0] == 0.0
