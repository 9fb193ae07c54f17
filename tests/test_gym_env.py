"""Gymnasium env tuav/ChargingGrid-v0: env checker, spaces, action mask, errors, determinism."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sim.envs.gym_env
from companion.core import grid
from companion.core.mission import load_mission
from sim.model.episode import simulate_episode

ROOT = Path(__file__).resolve().parents[1]
SCEN1 = str(ROOT / "mission_configs" / "scenario-1.yaml")


@pytest.fixture()
def env():
    e = gym.make("tuav/ChargingGrid-v0", mission=SCEN1)
    try:
        yield e
    finally:
        e.close()


def test_env_checker(env):
    check_env(env.unwrapped)


def test_env_checker_many_action_seeds():
    # The checker draws an action before a seeded reset: it must pass whatever the action space's RNG.
    for seed in range(10):
        e = gym.make("tuav/ChargingGrid-v0", mission=SCEN1).unwrapped
        e.action_space.seed(seed)
        check_env(e)


def test_env_checker_other_scenarios():
    for k in (2, 3):
        mission = ROOT / "mission_configs" / f"scenario-{k}.yaml"
        check_env(gym.make("tuav/ChargingGrid-v0", mission=str(mission)).unwrapped)


def test_make_with_module_prefix():
    e = gym.make("sim.envs.gym_env:tuav/ChargingGrid-v0", mission=SCEN1)
    assert e.observation_space.n == 1125
    e.close()


def test_spaces_and_mask(env):
    assert isinstance(env.observation_space, gym.spaces.Discrete) and env.observation_space.n == 9 * 5**3
    assert isinstance(env.action_space, gym.spaces.Discrete) and env.action_space.n == 9
    obs, info = env.reset(seed=0, options={"battery_wh": [80, 70, 90], "start_cell": (0, 0)})
    # cell 0, levels 4, 3, 4: 0*125 + 4*25 + 3*5 + 4 = 119
    assert obs == 119 and env.observation_space.contains(obs)
    assert info["action_mask"].dtype == np.int8
    assert np.flatnonzero(info["action_mask"]).tolist() == [4, 5, 7, 8]
    env.action_space.seed(0)
    assert {env.action_space.sample(mask=info["action_mask"]) for _ in range(100)} == {4, 5, 7, 8}
    # without a mask only what is legal in every cell: hover on a 3 x 3 grid
    assert {env.action_space.sample() for _ in range(20)} == {grid.HOVER}
    obs, _reward, term, trunc, info = env.step(8)  # NE: to (1,1) = cell 4
    assert info["cell"] == 4 and info["action_mask"].sum() == 9 and not term and not trunc
    assert obs // 125 == 4


def test_unavailable_action_raises(env):
    env.reset(seed=0, options={"battery_wh": [80, 70, 90], "start_cell": (0, 0)})
    with pytest.raises(ValueError, match="unavailable in cell"):
        env.step(0)  # SW from the south-west corner
    with pytest.raises(ValueError, match="outside Discrete"):
        env.step(9)


def test_step_before_reset_and_after_end():
    e = sim.envs.gym_env.ChargingGridEnv(SCEN1)
    with pytest.raises(RuntimeError, match="reset"):
        e.step(4)
    e.reset(seed=1)
    for _ in range(10_000):
        _, _, term, _trunc, _ = e.step(4)
        if term:
            break
    assert term
    with pytest.raises(RuntimeError, match="episode is over"):
        e.step(4)


def _rollout(env, seed):
    obs, info = env.reset(seed=seed)
    env.action_space.seed(seed)
    traj = [(int(obs), tuple(info["battery_wh"]))]
    total = 0.0
    for _ in range(10_000):
        obs, r, term, trunc, info = env.step(env.action_space.sample(mask=info["action_mask"]))
        traj.append((int(obs), r))
        total += r
        if term or trunc:
            break
    return traj, total, info["flying_time_s"]


def test_determinism(env):
    a = _rollout(env, 42)
    b = _rollout(env, 42)
    assert a[0] == b[0] and a[1] == b[1] and np.array_equal(a[2], b[2])
    c = _rollout(env, 43)
    assert c[0] != a[0]


def test_matches_simulate_episode(env):
    # The env and tuav simulate step the same model: replaying simulate's actions gives its numbers.
    d = simulate_episode(load_mission(SCEN1), "oracle", [80.0, 70.0, 90.0], (1, 2))
    env.reset(seed=0, options={"battery_wh": [80.0, 70.0, 90.0], "start_cell": (1, 2)})
    for st in d["steps"]:
        _obs, r, term, _, info = env.step(st["action"])
        assert info["cell"] == st["cell"] and r == st["reward"]
        assert info["battery_wh"].tolist() == st["battery_wh"]
    assert term
    assert (info["flying_time_s"] / 60).tolist() == d["flying_time_min"]


def test_render_ansi():
    e = sim.envs.gym_env.ChargingGridEnv(SCEN1, render_mode="ansi")
    e.reset(seed=0, options={"start_cell": 4})
    text = e.render()
    assert "T" in text and "0" in text and "t=0s" in text


def test_reset_random_conditions_in_range(env):
    for seed in range(20):
        _, info = env.reset(seed=seed)
        assert ((info["battery_wh"] >= 60) & (info["battery_wh"] <= 100)).all()
        assert 0 <= info["cell"] < 9
    assert grid.N_ACTIONS == 9


def test_5x5_grid_four_ruavs():
    import yaml

    from companion.core.mission import mission_from_dict

    d = yaml.safe_load(Path(SCEN1).read_text())
    d["grid"].update(rows=5, cols=5)
    d["ruavs"] = [{"cell": c} for c in ([0, 0], [4, 4], [2, 3], [4, 0])]
    d["deployment"]["ruav_system_ids"] = [11, 12, 13, 14]
    e = gym.make("tuav/ChargingGrid-v0", mission=mission_from_dict(d, "5x5")).unwrapped
    assert e.observation_space.n == 25 * 5**4
    check_env(e)
    obs, info = e.reset(seed=5, options={"start_cell": (4, 4), "battery_wh": [100, 100, 100, 100]})
    # cell 24, all levels 4: 24*625 + 4*125 + 4*25 + 4*5 + 4 = 15624 (the last state)
    assert obs == 15624 and np.flatnonzero(info["action_mask"]).tolist() == [0, 1, 3, 4]
