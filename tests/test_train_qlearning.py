"""Training: the kernel's Q-learning equals its plain-Python twin (sim.learn.qlearning_reference); determinism."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from engine_missions import MISSIONS

from companion.core.errors import UserError
from companion.core.policy_file import load_policy, save_policy
from sim.evaluate.charger import compare, evaluate, sample_conditions
from sim.learn import qlearning as train
from sim.learn.qlearning_reference import q_learning


@pytest.mark.parametrize("name", ["scenario-1", "grid-5x5-4"])
@pytest.mark.parametrize("protocol", train.PROTOCOLS)
def test_kernel_equals_python_q_learning(name, protocol):
    mission = MISSIONS[name]()
    proto = train.get_protocol(protocol, mission).with_episodes(25)  # eps from 1 to 0 within the run
    assert 0 < proto.eps_zero_episode < 25
    res = train.train(mission, proto, seed=3)
    q_ref, flying_ref = q_learning(mission, proto, seed=3)
    np.testing.assert_array_equal(res.q, q_ref)
    np.testing.assert_array_equal(res.episode_flying_time_min, flying_ref)
    assert res.steps > 25 * 100


def test_same_seed_bit_identical_any_chunking():
    mission = MISSIONS["scenario-1"]()
    a = train.train(mission, "paper", seed=11, episodes=3000)
    b = train.train(mission, "paper", seed=11, episodes=3000, chunk_episodes=7)
    c = train.train(mission, "paper", seed=12, episodes=3000)
    assert a.q.tobytes() == b.q.tobytes()
    np.testing.assert_array_equal(a.episode_flying_time_min, b.episode_flying_time_min)
    assert a.q.tobytes() != c.q.tobytes()
    assert np.isfinite(a.q).all() and a.q.shape == (mission.n_states, 9)


def test_evaluation_is_deterministic():
    mission = MISSIONS["scenario-1"]()
    c1, c2 = sample_conditions(mission, 500, 4), sample_conditions(mission, 500, 4)
    np.testing.assert_array_equal(c1.battery_wh, c2.battery_wh)
    np.testing.assert_array_equal(c1.start_cell, c2.start_cell)
    lo, hi = mission.battery.init_range_wh
    assert ((c1.battery_wh >= lo) & (c1.battery_wh <= hi)).all()
    r1, r2 = evaluate(mission, "random", c1, seed=9), evaluate(mission, "random", c2, seed=9)
    np.testing.assert_array_equal(r1.flying_time_min, r2.flying_time_min)
    r3 = evaluate(mission, "random", c1, seed=10)
    assert not np.array_equal(r1.flying_time_min, r3.flying_time_min)


def test_short_training_beats_random_paired():
    mission = MISSIONS["scenario-1"]()
    res = train.train(mission, train.DEPLOYMENT_PROTOCOL, seed=0, episodes=5000)
    cond = sample_conditions(mission, 2000, 1)
    out = compare(mission, {"q": res.q, "random": "random"}, cond)
    (pair,) = out["paired"]
    assert pair["mean_diff_min"] > 3 * pair["se_min"], pair
    assert pair["verdict"] == "q better"


def test_5x5_four_ruavs_trains_and_beats_random():
    mission = MISSIONS["grid-5x5-4"]()
    res = train.train(mission, train.DEPLOYMENT_PROTOCOL, seed=0, episodes=5000)
    assert res.q.shape == (25 * 5**4, 9)
    cond = sample_conditions(mission, 1000, 2)
    out = compare(mission, {"q": res.q, "random": "random", "no-charge": "no-charge"}, cond)
    d = {(p["a"], p["b"]): p for p in out["paired"]}
    assert d[("q", "random")]["mean_diff_min"] > 3 * d[("q", "random")]["se_min"]
    assert d[("random", "no-charge")]["mean_diff_min"] > 0


def test_protocols_and_errors():
    mission = MISSIONS["scenario-1"]()
    paper = train.get_protocol("paper", mission)
    ql = mission.qlearning
    assert (paper.episodes, paper.eps_zero_episode, paper.alpha, paper.gamma) == (
        ql.episodes, ql.eps_zero_episode, ql.alpha, ql.gamma)
    eps = paper.eps_schedule()
    assert eps[0] == 1.0 and eps[ql.eps_zero_episode] == 0.0 and eps[-1] == 0.0
    assert eps[ql.eps_zero_episode // 2] == pytest.approx(0.5)
    np.testing.assert_array_equal(paper.alpha_table(), [ql.alpha])
    assert set(train.PROTOCOLS) == {"paper", train.DEPLOYMENT_PROTOCOL}
    dec = train.get_protocol(train.DEPLOYMENT_PROTOCOL, mission).alpha_table()
    assert dec[0] == 1.0 and np.all(np.diff(dec) <= 0)
    assert paper.with_episodes(500).eps_zero_episode == 400
    with pytest.raises(UserError, match="unknown training protocol"):
        train.get_protocol("nope", mission)
    with pytest.raises(UserError, match="episodes"):
        train.train(mission, "paper", episodes=0)
    assert dataclasses.asdict(paper) == paper.to_dict()


def test_metadata_round_trips_through_policy_file(tmp_path):
    mission = MISSIONS["scenario-1"]()
    res = train.train(mission, "paper", seed=2, episodes=200)
    meta = train.training_metadata(res)
    assert meta["protocol"] == "paper" and meta["seed"] == 2 and meta["episodes"] == 200
    path = save_policy(tmp_path / "p.npz", res.q, mission, meta)
    pol = load_policy(path, mission)
    assert pol.q.tobytes() == res.q.tobytes()
    assert pol.meta["training"]["parameters"]["alpha"] == mission.qlearning.alpha
