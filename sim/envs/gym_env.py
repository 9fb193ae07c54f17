"""Gymnasium env ``tuav/ChargingGrid-v0`` over the reference model (sim/model/reference.py).

Fleet missions (several chargers or moving rUAVs) get ``sim.envs.fleet_envs.FleetGymEnv`` from the same id.

Registered when this module is imported (``import sim.envs.gym_env``); ``gymnasium.make`` can also
import it itself: ``gymnasium.make("sim.envs.gym_env:tuav/ChargingGrid-v0", mission=PATH)``.
It is not registered on ``import sim``, so the command line does not pay for importing gymnasium.

- observation: ``Discrete(n_states)``, the state index of companion.core.grid.state_index;
- actions: ``Discrete(9)`` (companion.core.grid's action table); ``info["action_mask"]`` (int8 [9])
  marks the actions available in the current cell. An unavailable action raises ``ValueError``.
  A random agent samples ``action_space.sample(mask=info["action_mask"])``. Without a mask,
  ``sample()`` draws from the actions available in *every* cell (hover on any grid of 2+ rows
  and columns): the space does not know the state, and gymnasium's env checker draws an action
  before a seeded ``reset()`` and then steps with it, so only a state-independent choice is
  always legal;
- reward: docs/model.md's step reward; ``terminated`` when every rUAV has left; never truncated
  (every validated mission's episode ends: max received power < consumption);
- randomness: only ``reset(seed=...)`` seeds (gymnasium's ``np_random``); the initial batteries
  and start cell are drawn from it as in sim.model.reference.random_initial_state. ``reset(options=...)``
  can fix them: ``{"battery_wh": [...], "start_cell": (row, col) or index}``;
- info: ``action_mask``, ``cell``, ``t_s``, ``battery_wh``, ``live``, ``flying_time_s`` (-1 while
  flying), and after a step ``harvested_wh`` and ``left`` (per rUAV, that step).
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from companion.core import grid
from companion.core.mission import Mission, load_mission
from sim.model import reference as model
from sim.model.episode import check_batteries, parse_start_cell

ENV_ID = "tuav/ChargingGrid-v0"


class MaskedDiscrete(spaces.Discrete):
    """Discrete(n) whose unmasked ``sample()`` draws only actions that are legal in every state."""

    def __init__(self, n: int, always_available: np.ndarray, seed=None):
        super().__init__(n, seed=seed)
        self.always_available = np.asarray(always_available, dtype=np.int8)

    def sample(self, mask=None, probability=None):
        if mask is None and probability is None:
            mask = self.always_available
        return super().sample(mask=mask, probability=probability)


class ChargingGridEnv(gym.Env):
    metadata: ClassVar[dict] = {"render_modes": ["ansi"], "render_fps": 1}

    def __init__(self, mission: str | Mission, render_mode: str | None = None):
        self.mission = mission if isinstance(mission, Mission) else load_mission(mission)
        self.arrays = model.model_arrays(self.mission)
        self.observation_space = spaces.Discrete(self.arrays.n_states)
        everywhere = (self.arrays.next_cell >= 0).all(axis=0).astype(np.int8)
        self.action_space = MaskedDiscrete(grid.N_ACTIONS, everywhere)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        self._state: model.EpisodeState | None = None

    # -------------------------------------------------------------- helpers

    def _mask(self) -> np.ndarray:
        return model.available(self.arrays, self._state.cell)

    def _obs(self) -> np.int64:
        return np.int64(model.observe(self.arrays, self._state))

    def _info(self) -> dict[str, Any]:
        s = self._state
        return {
            "action_mask": self._mask(),
            "cell": int(s.cell),
            "t_s": float(s.t_s),
            "battery_wh": s.battery_wh.copy(),
            "live": s.live.copy(),
            # -1 while the rUAV still flies (not NaN: NaN != NaN breaks gymnasium's determinism check)
            "flying_time_s": np.where(s.live, -1.0, s.flying_time_s),
        }

    # -------------------------------------------------------------- gymnasium API

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"battery_wh", "start_cell"}
        if unknown:
            raise ValueError(f"reset options: unknown {sorted(unknown)}; expected battery_wh, start_cell")
        s = model.random_initial_state(self.arrays, self.np_random)
        if "battery_wh" in options:
            s = model.initial_state(self.arrays, check_batteries(self.mission, options["battery_wh"]), s.cell)
        if "start_cell" in options:
            s.cell = parse_start_cell(self.mission, options["start_cell"])
        self._state = s
        return self._obs(), self._info()

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        if self._state.done:
            raise RuntimeError("the episode is over (every rUAV has left): call reset()")
        a = int(action)
        if not 0 <= a < grid.N_ACTIONS:
            raise ValueError(f"action {action!r} is outside Discrete(9)")
        if not self._mask()[a]:
            avail = np.flatnonzero(self._mask()).tolist()
            raise ValueError(f"action {a} ({grid.ACTION_NAMES[a]}) is unavailable in cell "
                             f"{grid.cell_rowcol(self._state.cell, self.arrays.cols)}: it leaves the grid; "
                             f"available: {avail} (see info['action_mask'])")
        r = model.step(self.arrays, self._state, a)
        info = self._info()
        info["harvested_wh"] = r.harvested_wh.copy()
        info["left"] = r.left.copy()
        return self._obs(), float(r.reward), bool(r.done), False, info

    def render(self):
        if self.render_mode != "ansi" or self._state is None:
            return None
        s, m = self._state, self.arrays
        rows = []
        for r in reversed(range(m.rows)):  # north at the top
            row = ""
            for c in range(m.cols):
                k = grid.cell_index(r, c, m.cols)
                mark = "T" if k == s.cell else "."
                if k in m.ruav_cells:
                    i = int(np.flatnonzero(m.ruav_cells == k)[0])
                    mark += str(i) if s.live[i] else "x"
                row += f"{mark:>3}"
            rows.append(row)
        return "\n".join(rows) + f"\nt={s.t_s:.0f}s B=" + ",".join(f"{b:.1f}" for b in s.battery_wh) + "\n"


def make_env(mission: str | Mission, render_mode: str | None = None) -> gym.Env:
    """The env of a mission: ``ChargingGridEnv`` for one charger with static rUAVs (today's), else the
    fleet env (``sim.envs.fleet_envs.FleetGymEnv``: Box observation, MultiDiscrete joint action)."""
    m = mission if isinstance(mission, Mission) else load_mission(mission)
    if m.is_paper_shaped:
        return ChargingGridEnv(m, render_mode=render_mode)
    from sim.envs.fleet_envs import FleetGymEnv

    return FleetGymEnv(m, render_mode=render_mode)


def register() -> None:
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="sim.envs.gym_env:make_env")


register()
