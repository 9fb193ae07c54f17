"""Fleet missions as environments: a PettingZoo ``ParallelEnv`` (one agent per charger) and a Gymnasium
env with a ``MultiDiscrete`` joint action. Both step the plain-Python fleet model (sim/model/fleet_reference.py,
the compiled engine's tested twin).

Observation (both): the fleet-v2 observation (``companion.core.network_policy.observation``: docs/model.md's
fleet observation, then where each rUAV will be during the coming step), ``Box(0, 1, (3K + 6n,),
float64)``, the same for every charger (the chargers share what they see).

Action masks:
- Gymnasium: ``info["action_mask"]`` is a tuple of K int8 [9] masks, the moves of each charger that
  belong to at least one available joint move; an unavailable joint move (shared cell, swap, off the
  grid, a dropped charger moving) raises ``ValueError``. The unmasked ``sample()`` draws the all-hover
  joint move, the only one available in every state (gymnasium's checker steps with it before any
  reset of the state).
- PettingZoo: ``infos[agent]["action_mask"]`` (int8 [9]) marks the moves onto the grid that enter no
  other charger's current cell (a dropped charger: hover only). Agents choose independently, so two may
  pick the same free cell: **(D)** the later charger (index order) then hovers. With these masks and
  that rule every joint move the env applies is available by docs/model.md's joint-move rule (hover is
  always in the mask: no one can enter a charger's current cell). A masked-out move is not taken
  either: that charger hovers **(D)** (PettingZoo's seed test steps with unmasked samples);
  ``infos[agent]["applied_action"]`` says what was applied.
Rewards: docs/model.md's step reward, shared by every charger (a cooperative game). An agent is terminated
when every rUAV has left; never truncated (every validated mission's episode ends).
Randomness: ``reset(seed=...)`` draws the batteries, then distinct start cells, then the episode key
(the rUAVs' random walks) from the env's own generator.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from companion.core import grid, network_policy
from companion.core.mission import Mission, load_mission
from sim.model import fleet_reference as ref
from sim.model.episode import check_batteries
from sim.model.reference import ModelArrays, model_arrays


def _draw_start(fa: ModelArrays, mission: Mission, rng: np.random.Generator):
    battery = rng.uniform(fa.init_lo_wh, fa.init_hi_wh, size=fa.n_ruavs)
    cells = rng.permutation(fa.n_cells)[: fa.n_chargers].astype(np.int64)
    listed = mission.chargers.start_cells
    if listed is not None:
        cells = np.array([r * mission.grid.cols + c for r, c in listed], dtype=np.int64)
    key = int(rng.integers(0, np.iinfo(np.int64).max))
    return battery, cells, key


def reset_state(fa, mission, rng, options, strict=True):
    options = options or {}
    unknown = set(options) - {"battery_wh", "start_cells"}
    if unknown and strict:
        raise ValueError(f"reset options: unknown {sorted(unknown)}; expected battery_wh, start_cells")
    battery, cells, key = _draw_start(fa, mission, rng)
    if "battery_wh" in options:
        battery = check_batteries(mission, options["battery_wh"])
    if "start_cells" in options:
        from sim.model.fleet_episode import parse_start_cells

        cells = parse_start_cells(mission, [tuple(c) for c in options["start_cells"]])
    return ref.initial_state(fa, battery, cells, key)


class AllHoverMultiDiscrete(spaces.MultiDiscrete):
    """MultiDiscrete([9] * K) whose unmasked ``sample()`` is all-hover, the joint move legal in every state."""

    def sample(self, mask=None, probability=None):
        if mask is None and probability is None:
            return np.full(self.nvec.shape, grid.HOVER, dtype=self.dtype)
        return super().sample(mask=mask, probability=probability)


class FleetGymEnv(gym.Env):
    metadata: ClassVar[dict] = {"render_modes": ["ansi"], "render_fps": 1}

    def __init__(self, mission: str | Mission, render_mode: str | None = None):
        self.mission = mission if isinstance(mission, Mission) else load_mission(mission)
        self.fa = model_arrays(self.mission)
        k, n = self.fa.n_chargers, self.fa.n_ruavs
        self.observation_space = spaces.Box(0.0, 1.0, (network_policy.observation_size(k, n),), dtype=np.float64)
        self.action_space = AllHoverMultiDiscrete([grid.N_ACTIONS] * k)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        self.model_state: ref.FleetState | None = None  # the model's state (sim.model.fleet_reference) it is at

    def _info(self) -> dict[str, Any]:
        s = self.model_state
        masks = ref.charger_masks(self.fa, s.charger_cells, ref.dropped(self.fa, s))
        return {"action_mask": tuple(masks), "charger_cells": s.charger_cells.copy(), "ruav_cells": s.ruav_cells.copy(),
                "t_s": float(s.t_s), "battery_wh": s.battery_wh.copy(), "live": s.live.copy(),
                "flying_time_s": np.where(s.live, -1.0, s.flying_time_s)}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.model_state = reset_state(self.fa, self.mission, self.np_random, options)
        return ref.observation(self.fa, self.model_state), self._info()

    def step(self, action):
        if self.model_state is None:
            raise RuntimeError("call reset() before step()")
        if self.model_state.done:
            raise RuntimeError("the episode is over (every rUAV has left): call reset()")
        acts = np.asarray(action, dtype=np.int64).reshape(-1)
        if acts.shape != (self.fa.n_chargers,) or acts.min() < 0 or acts.max() >= grid.N_ACTIONS:
            raise ValueError(f"action {action!r} is not one move in 0..8 per charger ({self.fa.n_chargers})")
        r = ref.step(self.fa, self.model_state, ref.joint_action(acts))  # ValueError if unavailable
        info = self._info()
        info["harvested_wh"] = r.harvested_wh.copy()
        info["left"] = r.left.copy()
        return ref.observation(self.fa, self.model_state), float(r.reward), bool(r.done), False, info

    def render(self):
        if self.render_mode != "ansi" or self.model_state is None:
            return None
        return render_ansi(self.fa, self.model_state)


def render_ansi(fa: ModelArrays, s: ref.FleetState) -> str:
    rows = []
    for r in reversed(range(fa.rows)):
        row = ""
        for c in range(fa.cols):
            cell = r * fa.cols + c
            mark = "".join(f"T{j}" for j in range(fa.n_chargers) if s.charger_cells[j] == cell)
            here = [i for i in range(fa.n_ruavs) if s.ruav_cells[i] == cell and s.live[i]]
            mark += "".join(str(i) for i in here) or "."
            row += f"{mark:>5}"
        rows.append(row)
    return "\n".join(rows) + f"\nt={s.t_s:.0f}s B=" + ",".join(f"{b:.1f}" for b in s.battery_wh) + "\n"


def parallel_env(mission: str | Mission, render_mode: str | None = None):
    """The PettingZoo ParallelEnv of a fleet mission (``sim.envs.fleet_parallel.FleetParallelEnv``; imports
    pettingzoo only when asked for)."""
    from sim.envs.fleet_parallel import FleetParallelEnv

    return FleetParallelEnv(mission, render_mode)
