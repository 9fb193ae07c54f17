"""Fleet missions as environments: PettingZoo's parallel_api_test and parallel_seed_test, Gymnasium's
env checker on the MultiDiscrete fleet env, and both envs against the fleet model."""

from __future__ import annotations

import pickle
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test, parallel_seed_test

import sim.envs.gym_env
from companion.core import grid
from sim.envs.fleet_envs import FleetGymEnv, parallel_env
from sim.envs.fleet_parallel import FleetParallelEnv
from sim.model import fleet_reference as ref
from sim.model.reference import model_arrays

# One worker runs every fleet test: the fleet kernels then compile once per test run, not once per
# worker (numba's compile dominates these tests' time in a fresh clone).
pytestmark = pytest.mark.xdist_group("fleet-kernels")

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "mission_configs"
ENV_MISSIONS = ["fleet-2x6", "mobile-5x5", "pair-3x3-dropout", "city-10x10"]


@pytest.mark.parametrize("name", ENV_MISSIONS)
def test_pettingzoo_parallel_api_test(name):
    parallel_api_test(parallel_env(str(CONFIGS / f"{name}.yaml")), num_cycles=400)


@pytest.mark.parametrize("name", ["fleet-2x6", "mobile-5x5"])
def test_pettingzoo_parallel_seed_test(name):
    parallel_seed_test(lambda: parallel_env(str(CONFIGS / f"{name}.yaml")), num_cycles=200)


@pytest.mark.parametrize("name", ENV_MISSIONS)
def test_gymnasium_env_checker_fleet(name):
    env = gym.make(sim.envs.gym_env.ENV_ID, mission=str(CONFIGS / f"{name}.yaml"))
    assert isinstance(env.unwrapped, FleetGymEnv)
    assert env.action_space.shape == (env.unwrapped.fa.n_chargers,)
    check_env(env.unwrapped, skip_render_check=True)


def test_one_charger_mission_keeps_todays_env():
    env = gym.make(sim.envs.gym_env.ENV_ID, mission=str(CONFIGS / "scenario-1.yaml"))
    assert isinstance(env.unwrapped, sim.envs.gym_env.ChargingGridEnv)


def test_parallel_env_applies_available_joint_moves_and_shares_reward():
    env = parallel_env(str(CONFIGS / "fleet-2x6.yaml"))
    _obs, infos = env.reset(seed=3, options={"start_cells": [(0, 0), (0, 2)], "battery_wh": [90.0] * 6})
    rng = np.random.default_rng(0)
    fa = env.fa
    steps = 0
    while env.agents and steps < 2000:  # bounded: an episode here is < 320 steps
        before = [infos[a]["cell"] for a in env.possible_agents]
        actions = {a: int(rng.choice(np.flatnonzero(infos[a]["action_mask"]))) for a in env.agents}
        _obs, rewards, _terms, _truncs, infos = env.step(actions)
        after = [infos[a]["cell"] for a in env.possible_agents]
        assert after[0] != after[1]
        assert not (after[0] == before[1] and after[1] == before[0])
        assert len(set(rewards.values())) == 1
        steps += 1
    assert not env.agents and steps < 2000
    # two chargers asking for the same free cell: the later one hovers (D)
    env.reset(seed=1, options={"start_cells": [(0, 0), (0, 2)]})
    east, west = 5, 3
    _, _, _, _, infos = env.step({"charger_0": east, "charger_1": west})
    assert [infos[a]["cell"] for a in env.possible_agents] == [1, 2]
    assert infos["charger_1"]["applied_action"] == grid.HOVER
    assert fa.n_chargers == 2


def test_gym_fleet_env_matches_model_and_refuses_unavailable():
    env = FleetGymEnv(str(CONFIGS / "pair-3x3-dropout.yaml"))
    obs, info = env.reset(seed=0, options={"battery_wh": [80.0, 70.0, 90.0], "start_cells": [(0, 0), (2, 2)]})
    assert obs.shape == (3 * 2 + 6 * 3,)  # fleet-v2
    with pytest.raises(ValueError, match="unavailable"):
        env.step([8, 0])  # (0,0) NE -> (1,1) and (2,2) SW -> (1,1): shared cell
    fa = model_arrays(env.mission)
    s = ref.initial_state(fa, [80.0, 70.0, 90.0], [0, 8], env.model_state.key)
    _, reward, *_ = env.step([grid.HOVER, grid.HOVER])
    r = ref.step(fa, s, ref.joint_action([grid.HOVER, grid.HOVER]))
    assert reward == r.reward
    masks = info["action_mask"]
    assert len(masks) == 2 and masks[0][grid.HOVER] == 1 and masks[0][0] == 0  # SW leaves the grid at (0,0)


def test_parallel_env_pickles_mid_episode_and_is_its_class():
    """A module-level class: an env pickles (as vectorised wrappers send it to workers), the copy is a
    FleetParallelEnv and goes on exactly as the original from the same state."""
    env = parallel_env(str(CONFIGS / "mobile-5x5.yaml"))
    assert isinstance(env, FleetParallelEnv)
    env.reset(seed=4)
    for _ in range(3):
        env.step({a: 5 for a in env.agents})
    copy = pickle.loads(pickle.dumps(env))  # noqa: S301 (bytes this test just made)
    assert isinstance(copy, FleetParallelEnv) and copy is not env
    for _ in range(20):
        acts = {a: 1 for a in env.agents}
        got, want = copy.step(acts), env.step(acts)
        for g, w in zip(got, want, strict=True):
            assert g.keys() == w.keys()
            for agent in g:
                np.testing.assert_equal(g[agent], w[agent])
