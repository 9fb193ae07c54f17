"""The fleet model as plain Python, one step at a time: the twin of ``sim.engine.kernels.run_episode``.

Readable top to bottom (docs/model.md, "Fleets"); the tests step it beside the compiled kernel with the
same joint actions and compare everything. The Gymnasium and PettingZoo envs step through it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.core import grid, network_policy
from sim.engine import kernels as engine
from sim.model import reference as model
from sim.model.reference import ModelArrays


@dataclass
class FleetState:
    t: int  # steps taken
    charger_cells: np.ndarray  # int64 [K]
    ruav_cells: np.ndarray  # int64 [n]
    battery_wh: np.ndarray  # float64 [n]
    live: np.ndarray  # bool [n]
    flying_time_s: np.ndarray  # float64 [n], NaN while live
    key: int  # the episode's own stream (random walks)
    t_s: float = 0.0  # the step's start time, summed step by step as in sim.model.reference

    @property
    def done(self) -> bool:
        return not self.live.any()


@dataclass(frozen=True)
class FleetStep:
    joint_action: int
    harvested_wh: np.ndarray  # [n]
    left: np.ndarray  # bool [n]
    reward: float
    done: bool


def initial_state(fa: ModelArrays, battery_wh, charger_cells, key: int = 0) -> FleetState:
    b = np.asarray(battery_wh, dtype=np.float64).copy()
    cells = np.asarray(charger_cells, dtype=np.int64).reshape(-1).copy()
    if b.shape != (fa.n_ruavs,) or cells.shape != (fa.n_chargers,):
        raise ValueError(f"expected {fa.n_ruavs} batteries and {fa.n_chargers} charger cells")
    if len(set(cells.tolist())) != fa.n_chargers:
        raise ValueError(f"charger cells {cells.tolist()} must be distinct")
    return FleetState(0, cells, fa.ruav_cells.copy(), b, np.ones(fa.n_ruavs, dtype=bool),
                      np.full(fa.n_ruavs, np.nan), int(key))


def dropped(fa: ModelArrays, s: FleetState) -> np.ndarray:
    """bool [K]: the chargers that have dropped out by this step."""
    return s.t >= fa.dropout_step


def joint_action(actions) -> int:
    ja = 0
    for a in actions:
        ja = ja * grid.N_ACTIONS + int(a)
    return ja


def split_action(ja: int, k: int) -> list[int]:
    out = []
    for _ in range(k):
        ja, a = divmod(int(ja), grid.N_ACTIONS)
        out.append(a)
    return out[::-1]


def available_moves(fa: ModelArrays, cur, drop) -> np.ndarray:
    """bool [9^K]: the available joint moves (docs/model.md, "Fleets": on the grid, no shared cell, no swap, as
    ``companion.core.network_policy.joint_move_ok`` says; a dropped charger only hovers)."""
    k = fa.n_chargers
    ok = np.zeros(fa.n_joint_actions, dtype=bool)
    for ja in range(fa.n_joint_actions):
        acts = split_action(ja, k)
        if any(drop[j] and acts[j] != grid.HOVER for j in range(k)):
            continue
        new = [int(fa.next_cell[cur[j], acts[j]]) for j in range(k)]
        ok[ja] = network_policy.joint_move_ok([int(c) for c in cur], new)
    return ok


def charger_masks(fa: ModelArrays, cur, drop) -> np.ndarray:
    """int8 [K, 9]: per charger, the moves that belong to at least one available joint move."""
    ok = available_moves(fa, cur, drop)
    masks = np.zeros((fa.n_chargers, grid.N_ACTIONS), dtype=np.int8)
    for ja in np.flatnonzero(ok):
        for j, a in enumerate(split_action(int(ja), fa.n_chargers)):
            masks[j, a] = 1
    return masks


def move_ruavs(fa: ModelArrays, s: FleetState) -> None:
    """Paths and random walks at the start of step ``s.t`` (index order; gone rUAVs neither move nor block)."""
    for i in range(fa.n_ruavs):
        if not s.live[i]:
            continue
        if fa.mob_kind[i] == model.MOB_PATH:
            s.ruav_cells[i] = fa.path[i, (s.t // fa.every[i]) % fa.path_len[i]]
        elif fa.mob_kind[i] == model.MOB_WALK and engine.episode_uniform(s.key, s.t, i, 0) < fa.walk_p[i]:
            j = min(int(engine.episode_uniform(s.key, s.t, i, 1) * 8), 7)
            a = j if j < grid.HOVER else j + 1
            nc = int(fa.next_cell[s.ruav_cells[i], a])
            occupied = any(o != i and s.live[o] and s.ruav_cells[o] == nc for o in range(fa.n_ruavs))
            if nc >= 0 and not occupied:
                s.ruav_cells[i] = nc


def step(fa: ModelArrays, s: FleetState, ja: int) -> FleetStep:
    """Chargers move (joint action ``ja``), rUAVs move, then one step of energy; mutates ``s``."""
    drop = dropped(fa, s)
    if not 0 <= ja < fa.n_joint_actions or not available_moves(fa, s.charger_cells, drop)[ja]:
        raise ValueError(f"joint action {ja} {split_action(ja, fa.n_chargers)} is unavailable from charger cells "
                         f"{s.charger_cells.tolist()}")
    acts = split_action(ja, fa.n_chargers)
    s.charger_cells = np.array([fa.next_cell[s.charger_cells[j], acts[j]] for j in range(fa.n_chargers)],
                               dtype=np.int64)
    move_ruavs(fa, s)
    harvested = np.zeros(fa.n_ruavs)
    left = np.zeros(fa.n_ruavs, dtype=bool)
    t_s = s.t_s
    wh_per_w = fa.step_s / 3600.0
    for i in range(fa.n_ruavs):
        if not s.live[i]:
            continue
        pr = 0.0
        for j in range(fa.n_chargers):  # summed power of the live chargers, in index order
            if not drop[j]:
                pr += fa.pair_w[s.charger_cells[j], s.ruav_cells[i]]
        if fa.paper_shaped:  # one charger, static rUAVs: sim.model.reference.step's expression
            change = (pr - fa.consumption_w) * fa.step_s / 3600.0
            step_harvest = pr * fa.step_s / 3600.0
        else:  # (D) a fleet: one multiplication by T / 3600 (the engine's, for speed)
            change = (pr - fa.consumption_w) * wh_per_w
            step_harvest = pr * wh_per_w
        after = min(fa.capacity_wh, s.battery_wh[i] + change)
        if after < fa.reserve_wh:
            dt = (s.battery_wh[i] - fa.reserve_wh) / (fa.consumption_w - pr) * 3600.0
            harvested[i] = pr * dt / 3600.0
            s.flying_time_s[i] = t_s + dt
            s.battery_wh[i] = fa.reserve_wh
            s.live[i] = False
            left[i] = True
        else:
            harvested[i] = step_harvest
            s.battery_wh[i] = after
    s.t += 1
    s.t_s += fa.step_s
    total = 0.0
    for x in harvested:
        total += x
    reward = fa.mu * total + fa.nu * int(left.sum())
    return FleetStep(int(ja), harvested, left, float(reward), s.done)


def observation(fa: ModelArrays, s: FleetState) -> np.ndarray:
    """docs/model.md's fleet observation for function approximation (``companion.core.network_policy.observation``)."""
    return network_policy.observation(fa.rows, fa.cols, fa.capacity_wh, s.charger_cells, ~dropped(fa, s),
                                      s.ruav_cells, s.battery_wh, s.live, next_ruav_cells(fa, s))


def next_ruav_cells(fa: ModelArrays, s: FleetState) -> np.ndarray:
    """The cells the rUAVs will be on during step ``s.t`` as far as the mission tells (fleet-v2): a live
    path rUAV's next path cell, every other rUAV's current cell."""
    out = s.ruav_cells.copy()
    for i in range(fa.n_ruavs):
        if s.live[i] and fa.mob_kind[i] == model.MOB_PATH:
            out[i] = fa.path[i, (s.t // fa.every[i]) % fa.path_len[i]]
    return out
