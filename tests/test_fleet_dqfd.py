"""The DQfD learner (sim.learn.dqfd): its demonstrator's rule on observations is the engine's
most-battery-first move for move; spread states keep everything but the live chargers' cells; the
learner is seeded and reproducible and writes a network policy file the companion loads."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fleet_observation import observed_cells

from companion.core.mission import load_mission
from companion.core.network_policy import load_network_policy, save_network_policy
from sim.engine import kernels as fe
from sim.learn import dqfd
from sim.model.reference import model_arrays

pytestmark = pytest.mark.xdist_group("fleet-kernels")

CONFIGS = Path(__file__).resolve().parents[1] / "mission_configs"
MISSIONS = ["fleet-2x6", "city-10x10", "mobile-5x5", "pair-3x3-dropout", "scenario-1"]


def _transitions(mission, episodes, seed):
    fa = model_arrays(mission)
    obs, action, _, done, rows = dqfd.demonstrations(fa, mission, np.random.default_rng(seed), episodes,
                                                     fe.KIND_MOST_FIRST)
    buf = dqfd.Replay(rows, obs.shape[1], fa.n_chargers)
    buf.add(fa, obs, action, done, rows, fa.n_ruavs)
    return fa, buf


@pytest.mark.parametrize("name", MISSIONS)
def test_demonstrator_rule_is_the_engines_most_battery_first(name):
    mission = load_mission(CONFIGS / f"{name}.yaml")
    fa, buf = _transitions(mission, 12, 5)
    assert buf.size > 12 * 50
    labels = dqfd.most_battery_first_actions(fa, buf.obs[:buf.size])
    np.testing.assert_array_equal(labels, buf.act[:buf.size])  # the engine's own moves, every step
    moving = (buf.act[:buf.size] != 4).any(axis=1)
    assert moving.any()  # the check covers moves, not only hovering
    # the learning reward sums to the mean flying time in steps (an rUAV counts until the step it leaves)
    assert np.all((buf.rew[:buf.size] >= 0.0) & (buf.rew[:buf.size] <= dqfd.REWARD_SCALE))


def test_spread_states_move_only_the_live_chargers():
    mission = load_mission(CONFIGS / "pair-3x3-dropout.yaml")
    fa, buf = _transitions(mission, 4, 1)
    obs = buf.obs[:buf.size]
    out, labels, masks = dqfd.spread_states(fa, np.random.default_rng(2), obs, 3000)
    k = fa.n_chargers
    live = out[:, 2:3 * k:3] > 0.5
    assert (~live).any() and live.any()  # charger 1 drops out 90 steps in
    # everything but the chargers' cells is a demonstration row's
    rest = out[:, 3 * k:]
    src = {tuple(r) for r in obs[:, 3 * k:]}
    assert all(tuple(r) in src for r in rest[:200])
    cells = observed_cells(fa.rows, fa.cols, out, 0, k, 3)
    assert np.all(cells[:, 0] != cells[:, 1])
    assert len({tuple(c) for c in cells[live.all(axis=1)]}) > 20  # spread over the grid
    np.testing.assert_array_equal(labels, dqfd.most_battery_first_actions(fa, out))
    assert np.all(labels[~live] == 4)  # a dropped charger hovers
    assert masks[np.arange(len(labels))[:, None], np.arange(k)[None, :], labels].all()


def test_dqfd_is_seeded_and_reproducible(monkeypatch, tmp_path):
    for name, value in {"PRETRAIN_UPDATES": 30, "SPREAD_STATES": 2000, "DEMO_EPISODES": 4, "BATCH": 32,
                        "SPREAD_BATCH": 32, "EVAL_EPISODES": 8, "EVAL_EVERY": 8}.items():
        monkeypatch.setattr(dqfd, name, value)
    mission = load_mission(CONFIGS / "pair-3x3-dropout.yaml")
    a = dqfd.train_dqfd(mission, seed=3, episodes=16, hidden=(16, 16))
    b = dqfd.train_dqfd(mission, seed=3, episodes=16, hidden=(16, 16))
    c = dqfd.train_dqfd(mission, seed=4, episodes=16, hidden=(16, 16))
    assert a.updates > 30 and a.env_steps > 1000
    for x, y in zip(a.network.weights, b.network.weights, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not all(np.array_equal(x, y) for x, y in zip(a.network.weights, c.network.weights, strict=True))
    assert "seconds" not in a.metadata  # the file holds no wall-clock figure: same seed, same contents
    path = tmp_path / "a.npz"
    save_network_policy(path, a.network, mission, a.metadata)
    loaded = load_network_policy(path, mission)
    assert loaded.meta["training"] == b.metadata
    for x, y in zip(loaded.weights, b.network.weights, strict=True):
        np.testing.assert_array_equal(x, y)


def test_cli_train_dqfd_writes_a_network_policy(monkeypatch, tmp_path, capsys):
    from sim.cli import main

    for name, value in {"PRETRAIN_UPDATES": 10, "SPREAD_STATES": 500, "DEMO_EPISODES": 2, "BATCH": 32,
                        "SPREAD_BATCH": 32, "EVAL_EPISODES": 4}.items():
        monkeypatch.setattr(dqfd, name, value)
    out = tmp_path / "pair-dqfd.npz"
    cfg = CONFIGS / "pair-3x3-dropout.yaml"
    assert main(["train", "--mission", str(cfg), "--learner", "dqfd", "--episodes", "8", "--out", str(out),
                 "--no-progress"]) == 0
    assert "(dqfd, seed 0)" in capsys.readouterr().out
    policy = load_network_policy(out, load_mission(cfg))
    assert policy.meta["training"]["parameters"]["demonstrations"] == "most-battery-first"
