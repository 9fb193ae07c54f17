"""The DQfD learner (sim.learn.dqfd): its demonstrator's rule on observations is the engine's
most-battery-first move for move; spread states keep everything but the live chargers' cells; the
learner is seeded and reproducible and writes a network policy file the companion loads."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from companion.core.mission import load_mission
from companion.core.network_policy import load_network_policy, save_network_policy
from sim.engine import kernels as fe
from sim.learn import dqfd
from sim.learn.deep_q import Replay, obs_cells, replay_columns, transitions
from sim.model.reference import model_arrays

pytestmark = pytest.mark.xdist_group("fleet-kernels")

CONFIGS = Path(__file__).resolve().parents[1] / "mission_configs"
MISSIONS = ["fleet-2x6", "city-10x10", "mobile-5x5", "pair-3x3-dropout", "scenario-1"]


def _transitions(mission, episodes, seed):
    fa = model_arrays(mission)
    obs, action, reward, done, rows = dqfd.demonstrations(fa, mission, np.random.default_rng(seed), episodes,
                                                          fe.KIND_MOST_FIRST)
    learner = dqfd.DQfD()
    buf = Replay(rows, replay_columns(learner, fa, obs.shape[1]))
    buf.add(transitions(learner, fa, mission, dqfd.DEFAULTS.reward_scale, obs, action, reward, done, rows))
    return fa, {name: col[:buf.size] for name, col in buf.data.items()}


@pytest.mark.parametrize("name", MISSIONS)
def test_demonstrator_rule_is_the_engines_most_battery_first(name):
    mission = load_mission(CONFIGS / f"{name}.yaml")
    fa, buf = _transitions(mission, 12, 5)
    assert len(buf["obs"]) > 12 * 50
    labels = dqfd.most_battery_first_actions(fa, buf["obs"])
    np.testing.assert_array_equal(labels, buf["act"])  # the engine's own moves, every step
    np.testing.assert_array_equal(labels, buf["label"])
    moving = (buf["act"] != 4).any(axis=1)
    assert moving.any()  # the check covers moves, not only hovering
    # the learning reward sums to the mean flying time in steps (an rUAV counts until the step it leaves)
    assert np.all((buf["rew"] >= 0.0) & (buf["rew"] <= dqfd.DEFAULTS.reward_scale))


def test_spread_states_move_only_the_live_chargers():
    mission = load_mission(CONFIGS / "pair-3x3-dropout.yaml")
    fa, buf = _transitions(mission, 4, 1)
    obs = buf["obs"]
    out, labels, masks = dqfd.spread_states(fa, np.random.default_rng(2), obs, 3000)
    k = fa.n_chargers
    live = out[:, 2:3 * k:3] > 0.5
    assert (~live).any() and live.any()  # charger 1 drops out 90 steps in
    # everything but the chargers' cells is a demonstration row's
    rest = out[:, 3 * k:]
    src = {tuple(r) for r in obs[:, 3 * k:]}
    assert all(tuple(r) in src for r in rest[:200])
    cells = obs_cells(fa, out, 0, k, 3)
    assert np.all(cells[:, 0] != cells[:, 1])
    assert len({tuple(c) for c in cells[live.all(axis=1)]}) > 20  # spread over the grid
    np.testing.assert_array_equal(labels, dqfd.most_battery_first_actions(fa, out))
    assert np.all(labels[~live] == 4)  # a dropped charger hovers
    assert masks[np.arange(len(labels))[:, None], np.arange(k)[None, :], labels].all()


def test_dqfd_is_seeded_and_reproducible(tmp_path):
    cfg = dataclasses.replace(dqfd.DEFAULTS, pretrain_updates=30, spread_states=2000, demo_episodes=4, batch=32,
                              spread_batch=32, eval_episodes=8, eval_every=8, hidden=(16, 16))
    mission = load_mission(CONFIGS / "pair-3x3-dropout.yaml")
    a, b, c = (dqfd.train_dqfd(mission, seed=s, episodes=16, config=cfg) for s in (3, 3, 4))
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


def test_cli_train_dqfd_writes_a_network_policy(tmp_path, capsys):
    """The hyper-parameters are flags; the file records those set away from the learner's defaults."""
    from sim.cli import main

    out = tmp_path / "pair-dqfd.npz"
    cfg = CONFIGS / "pair-3x3-dropout.yaml"
    assert main(["train", "--mission", str(cfg), "--learner", "dqfd", "--episodes", "8", "--out", str(out),
                 "--no-progress", "--pretrain-updates", "10", "--spread-states", "500", "--demo-episodes", "2",
                 "--batch", "32", "--spread-batch", "32", "--eval-episodes", "4", "--hidden", "16,8"]) == 0
    assert "(dqfd, seed 0)" in capsys.readouterr().out
    policy = load_network_policy(out, load_mission(cfg))
    params = policy.meta["training"]["parameters"]
    assert params["demonstrations"] == "most-battery-first"
    assert (params["pretrain_updates"], params["batch"], params["hidden"]) == (10, 32, [16, 8])
    assert policy.layer_sizes[1:3] == [16, 8]


@pytest.mark.parametrize("args, words", [
    (["--learner", "residual", "--margin", "0.1"], "--margin: not a parameter of the residual learner"),
    (["--learner", "dqn", "--learning-rate", "-1"], "--learning-rate: expected a positive number, got -1.0"),
    (["--learner", "dqn", "--eps-end", "2"], "--eps-end: expected a value in [0, 1], got 2.0"),
    (["--learning-rate", "0.1"], "--learning-rate: a network learner's parameter"),
])
def test_cli_train_refuses_bad_hyper_parameters(tmp_path, capsys, args, words):
    from sim.cli import main

    rc = main(["train", "--mission", str(CONFIGS / "pair-3x3-dropout.yaml"), "--episodes", "8", "--out",
               str(tmp_path / "x.npz"), "--no-progress", *args])
    err = capsys.readouterr().err
    assert rc == 2 and words in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.npz").exists()
