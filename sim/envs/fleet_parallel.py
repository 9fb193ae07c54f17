"""The PettingZoo ``ParallelEnv`` of a fleet mission: one agent per charger (``sim.envs.fleet_envs`` says
what it observes, masks and rewards). A module-level class, so that an env pickles (vectorised
wrappers send envs to worker processes) and ``isinstance`` checks work; its own module, so that the
Gymnasium env does not import pettingzoo.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from companion.core import grid, network_policy
from companion.core.mission import Mission, load_mission
from sim.envs.fleet_envs import render_ansi, reset_state
from sim.model import fleet_reference as ref
from sim.model.reference import model_arrays


class FleetParallelEnv(ParallelEnv):
    """A fleet mission (a path or a loaded ``Mission``) as a cooperative PettingZoo game."""

    metadata: ClassVar[dict] = {"render_modes": ["ansi"], "name": "tuav_fleet_v0", "is_parallelizable": True}

    def __init__(self, mission, render_mode=None):
        self.mission = mission if isinstance(mission, Mission) else load_mission(mission)
        self.fa = model_arrays(self.mission)
        k, n = self.fa.n_chargers, self.fa.n_ruavs
        self.possible_agents = [f"charger_{j}" for j in range(k)]
        self.agents: list[str] = []
        self._obs_space = spaces.Box(0.0, 1.0, (network_policy.observation_size(k, n),), dtype=np.float64)
        self._act_space = spaces.Discrete(grid.N_ACTIONS)
        self.render_mode = render_mode
        self.model_state: ref.FleetState | None = None
        self._rng = np.random.default_rng()

    def observation_space(self, agent):
        return self._obs_space

    def action_space(self, agent):
        return self._act_space

    def _masks(self) -> np.ndarray:
        s = self.model_state
        drop = ref.dropped(self.fa, s)
        masks = np.zeros((self.fa.n_chargers, grid.N_ACTIONS), dtype=np.int8)
        cur = [int(c) for c in s.charger_cells]
        for j in range(self.fa.n_chargers):
            for a in range(grid.N_ACTIONS):
                if drop[j] and a != grid.HOVER:
                    continue
                # the joint-move rule's stricter variant with everyone else hovering: onto the grid,
                # into no other charger's current cell
                if network_policy.move_left(cur, cur, j, int(self.fa.next_cell[cur[j], a])):
                    masks[j, a] = 1
        return masks

    def _infos(self):
        masks = self._masks()
        s = self.model_state
        return {a: {"action_mask": masks[j], "cell": int(s.charger_cells[j]), "t_s": float(s.t_s)}
                for j, a in enumerate(self.agents)}

    def reset(self, seed=None, options=None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        # Other keys are ignored: PettingZoo's own api test resets with options={"options": 1}.
        self.model_state = reset_state(self.fa, self.mission, self._rng, options, strict=False)
        self.agents = list(self.possible_agents)
        obs = ref.observation(self.fa, self.model_state)
        return {a: obs.copy() for a in self.agents}, self._infos()

    def step(self, actions):
        if self.model_state is None or not self.agents:
            raise RuntimeError("call reset() before step()")
        masks = self._masks()
        s = self.model_state
        chosen = []
        taken: list[int] = []
        for j, agent in enumerate(self.possible_agents):
            a = int(actions[agent])
            if not 0 <= a < grid.N_ACTIONS:
                raise ValueError(f"{agent}: action {actions[agent]!r} is outside Discrete(9)")
            if not masks[j, a]:  # (D) a masked-out move is not taken: the charger hovers
                a = grid.HOVER
            nc = int(self.fa.next_cell[s.charger_cells[j], a])
            if nc in taken:  # (D) an earlier charger took that free cell this step: hover
                a, nc = grid.HOVER, int(s.charger_cells[j])
            chosen.append(a)
            taken.append(nc)
        r = ref.step(self.fa, s, ref.joint_action(chosen))
        obs = ref.observation(self.fa, s)
        done = r.done
        observations = {a: obs.copy() for a in self.agents}
        rewards = {a: float(r.reward) for a in self.agents}
        terminations = {a: done for a in self.agents}
        truncations = {a: False for a in self.agents}
        infos = self._infos()
        for j, a in enumerate(self.agents):
            infos[a]["applied_action"] = chosen[j]
        if done:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def render(self):
        if self.render_mode != "ansi" or self.model_state is None:
            return None
        return render_ansi(self.fa, self.model_state)

    def close(self):
        pass
