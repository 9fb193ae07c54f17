"""The model of docs/model.md as plain Python: one episode step, readable top to bottom.

This is the reference ("Python twin") of the compiled engine for one charger over static rUAVs:
the compiled kernels are tested against it step by step (tests/test_engine_twin.py). ``tuav
simulate`` and the Gymnasium env step through it too. ``ModelArrays`` here is the one arrays type
of every mission (fleets too), taken by this twin, the fleet twin ``sim.model.fleet_reference`` and
the engine ``sim.engine.kernels``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.core import grid
from companion.core.errors import UserError
from sim.model.hover_power import expected_harvest_power_table
from sim.model.transit_power import step_power_table

# The reference policies (docs/model.md, "Reference policies"), by the names the CLI and the evaluator take.
POLICY_NAMES = ("random", "static", "oracle", "no-charge")


# rUAV mobility kinds, as the compiled engine takes them (docs/model.md, "Fleets").
MOB_STATIC = 0
MOB_PATH = 1
MOB_WALK = 2
NEVER = np.iinfo(np.int64).max  # the drop-out step of a charger that never drops out


@dataclass(frozen=True)
class ModelArrays:
    """A mission reduced to the numbers the dynamics need: one type for every mission, taken by the
    plain-Python twins (this module, ``sim.model.fleet_reference``) and the compiled engine (``sim.engine.kernels``)."""

    rows: int
    cols: int
    n_ruavs: int
    levels: int
    harvest_w: np.ndarray  # float64 [cells, n_ruavs]: Pr for each charger cell and rUAV (its expectation
    # over the mission's hover error, if it has one: sim/model/hover_power.py)
    next_cell: np.ndarray  # int64 [cells, 9]: -1 where an action is unavailable
    capacity_wh: float
    consumption_w: float
    reserve_wh: float
    init_lo_wh: float
    init_hi_wh: float
    step_s: float
    mu: float
    nu: float
    centre_cell: int
    ruav_cells: np.ndarray  # int64 [n_ruavs] cell index of each rUAV (at the start, for moving ones)
    # Fleets (several chargers, moving rUAVs, drop-outs); one static charger: 1, static, never.
    n_chargers: int
    pair_w: np.ndarray  # float64 [cells, cells]: Friis power from a charger cell to an rUAV cell
    avail: np.ndarray  # int64 [cells, 9]: the available actions of each cell first, in index order
    n_avail: np.ndarray  # int64 [cells]
    mob_kind: np.ndarray  # int64 [n]: MOB_STATIC, MOB_PATH or MOB_WALK
    path: np.ndarray  # int64 [n, Lmax]
    path_len: np.ndarray  # int64 [n]
    every: np.ndarray  # int64 [n]
    walk_p: np.ndarray  # float64 [n]
    dropout_step: np.ndarray  # int64 [K]: first step without power (NEVER: never)
    static_cells: np.ndarray  # int64 [K]: the `static` baseline's cells (one charger: the centre cell)
    best_static_cells: np.ndarray  # int64 [K]
    tour: np.ndarray  # int64 [K, n]: rUAV indices in tour order, -1 padded
    tour_len: np.ndarray  # int64 [K]
    tour_dwell: int
    level_pow: np.ndarray  # int64 [n]: levels^(n-1-i), the levels' weights in the state index
    cell_pow: np.ndarray  # int64 [K]: cells^(K-1-k), the chargers' weights in the joint cell
    action_pow: np.ndarray  # int64 [K]: 9^(K-1-k), the chargers' weights in the joint action
    max_power_w: float  # the most power any rUAV can receive (companion.core.mission.max_summed_power_w)
    # float64 [cells, 9, n_ruavs]: the mean power over a step from a cell with an action, the hop
    # included (the mission's transit term, sim/model/transit_power.py); None: the charger moves at once
    step_power_w: np.ndarray | None = None

    @property
    def n_cells(self) -> int:
        return self.rows * self.cols

    @property
    def n_states(self) -> int:
        """Joint charger cells x levels (ordered tuples, shared cells included: a simple index)."""
        return grid.n_states(self.n_cells**self.n_chargers, self.n_ruavs, self.levels)

    n_table_states = n_states  # the fleet learners' name for it

    @property
    def cell_stride(self) -> int:
        return self.levels**self.n_ruavs

    @property
    def n_joint_actions(self) -> int:
        return grid.N_ACTIONS**self.n_chargers

    @property
    def table_bytes(self) -> int:
        return self.n_states * self.n_joint_actions * 8

    @property
    def mobile(self) -> bool:
        return bool((self.mob_kind != MOB_STATIC).any())

    @property
    def paper_shaped(self) -> bool:
        """One charger that never drops out, static rUAVs: today's model, computed with today's tables."""
        return self.n_chargers == 1 and not self.mobile and int(self.dropout_step[0]) == NEVER

    def max_steps(self) -> int:
        """An upper bound on an episode's length in steps (``longest_episode_s``)."""
        return math.ceil(longest_episode_s(self) / self.step_s) + 2


def longest_episode_s(m: ModelArrays) -> float:
    """Vehicle seconds of the longest episode the model allows (the slowest drain): a full battery,
    the most power any rUAV can receive all along."""
    slowest_w = m.consumption_w - m.max_power_w
    return (m.capacity_wh - m.reserve_wh) / slowest_w * 3600.0


def pair_power_table(mission) -> np.ndarray:
    """float64 [cells, cells]: power an rUAV at cell q receives from one charger over cell c.

    The same expression as ``companion.core.power.harvest_power_table`` (column q is that table's column
    for an rUAV at q, bit for bit), so a one-charger static mission sees today's powers.
    """
    from companion.core.power import received_power_w

    g = mission.grid
    rows = np.arange(g.rows * g.cols) // g.cols
    cols = np.arange(g.rows * g.cols) % g.cols
    table = np.empty((g.n_cells, g.n_cells))
    for q in range(g.n_cells):
        r, c = divmod(q, g.cols)
        dn = (rows - r) * g.cell_size_m
        de = (cols - c) * g.cell_size_m
        d = np.sqrt(dn**2 + de**2 + mission.radio.separation_m**2)
        table[:, q] = received_power_w(mission, d)
    return table


def model_arrays(mission) -> ModelArrays:
    from companion.core.mission import max_summed_power_w
    from sim.evaluate import baselines
    g, b = mission.grid, mission.battery
    harvest_w = expected_harvest_power_table(mission)
    if mission.hover_error is not None and harvest_w.max() >= b.consumption_w:  # the loader checked the nominal
        raise UserError(f"{mission.source}: hover_error: the expected overhead power {harvest_w.max():.3g} W must be "
                        f"below battery.consumption_w ({b.consumption_w} W), or the episode never ends")
    cells, k, n = g.n_cells, mission.n_chargers, mission.n_ruavs
    nxt = grid.transition_table(g.rows, g.cols)
    avail = np.full((cells, grid.N_ACTIONS), -1, dtype=np.int64)
    n_avail = np.zeros(cells, dtype=np.int64)
    for c in range(cells):
        acts = np.flatnonzero(nxt[c] >= 0)
        avail[c, : acts.size] = acts
        n_avail[c] = acts.size
    kinds = {"static": MOB_STATIC, "path": MOB_PATH, "random_walk": MOB_WALK}
    mobs = [mission.mobility(i) for i in range(n)]
    ruav0 = np.array(mission.ruav_cell_indices, dtype=np.int64)
    path = np.zeros((n, max(1, *(len(m.path) for m in mobs))), dtype=np.int64)
    path_len = np.ones(n, dtype=np.int64)
    for i, m in enumerate(mobs):
        if m.kind == "path":
            path[i, : len(m.path)] = [grid.cell_index(r, c, g.cols) for r, c in m.path]
            path_len[i] = len(m.path)
        else:
            path[i, 0] = ruav0[i]
    drop = mission.chargers.dropout_steps or (None,) * k
    pw = np.ascontiguousarray(pair_power_table(mission))
    best = baselines.best_static_cells(pw, ruav0, k)
    listed = mission.chargers.static_cells
    if listed is not None:
        static = np.array([grid.cell_index(r, c, g.cols) for r, c in listed], dtype=np.int64)
    elif k == 1:
        static = np.array([grid.centre_cell(g.rows, g.cols)], dtype=np.int64)  # the paper's: centre cell
    else:
        static = best.copy()
    tour, tour_len = baselines.tours(ruav0, g.cols, k)
    return ModelArrays(
        rows=g.rows, cols=g.cols, n_ruavs=n, levels=b.levels,
        harvest_w=harvest_w,
        next_cell=nxt,
        capacity_wh=b.capacity_wh, consumption_w=b.consumption_w, reserve_wh=b.reserve_wh,
        init_lo_wh=b.init_range_wh[0], init_hi_wh=b.init_range_wh[1],
        step_s=mission.step_s, mu=mission.reward.mu, nu=mission.reward.nu,
        centre_cell=grid.centre_cell(g.rows, g.cols),
        ruav_cells=ruav0,
        n_chargers=k, pair_w=pw, avail=avail, n_avail=n_avail,
        mob_kind=np.array([kinds[m.kind] for m in mobs], dtype=np.int64), path=path, path_len=path_len,
        every=np.array([m.every for m in mobs], dtype=np.int64),
        walk_p=np.array([m.p for m in mobs], dtype=np.float64),
        dropout_step=np.array([NEVER if s is None else s for s in drop], dtype=np.int64),
        static_cells=static, best_static_cells=best, tour=tour, tour_len=tour_len,
        tour_dwell=mission.chargers.tour_dwell,
        level_pow=np.array([b.levels ** (n - 1 - i) for i in range(n)], dtype=np.int64),
        cell_pow=np.array([cells ** (k - 1 - j) for j in range(k)], dtype=np.int64),
        action_pow=np.array([grid.N_ACTIONS ** (k - 1 - j) for j in range(k)], dtype=np.int64),
        max_power_w=max_summed_power_w(mission),
        step_power_w=step_power_table(mission, harvest_w, nxt),
    )


@dataclass
class EpisodeState:
    t_s: float
    cell: int
    battery_wh: np.ndarray  # float64 [n_ruavs]
    live: np.ndarray  # bool [n_ruavs]
    flying_time_s: np.ndarray  # float64 [n_ruavs], NaN while live

    @property
    def done(self) -> bool:
        return not self.live.any()


@dataclass(frozen=True)
class StepResult:
    action: int
    cell: int
    harvested_wh: np.ndarray  # per rUAV, this step
    left: np.ndarray  # bool per rUAV: left during this step
    reward: float
    done: bool


def initial_state(m: ModelArrays, battery_wh, start_cell: int) -> EpisodeState:
    b = np.asarray(battery_wh, dtype=np.float64).copy()
    if b.shape != (m.n_ruavs,):
        raise ValueError(f"expected {m.n_ruavs} batteries, got {b.shape}")
    return EpisodeState(0.0, int(start_cell), b, np.ones(m.n_ruavs, dtype=bool), np.full(m.n_ruavs, np.nan))


def random_initial_state(m: ModelArrays, rng: np.random.Generator) -> EpisodeState:
    """docs/model.md: batteries i.i.d. U(lo, hi), start cell uniform (drawn in that order)."""
    battery = rng.uniform(m.init_lo_wh, m.init_hi_wh, size=m.n_ruavs)
    return initial_state(m, battery, int(rng.integers(m.n_cells)))


def observe(m: ModelArrays, s: EpisodeState) -> int:
    lv = [grid.battery_level(s.battery_wh[i], m.capacity_wh, m.levels, bool(s.live[i])) for i in range(m.n_ruavs)]
    return grid.state_index(s.cell, lv, m.levels)


def available(m: ModelArrays, cell: int) -> np.ndarray:
    return (m.next_cell[cell] >= 0).astype(np.int8)


def step(m: ModelArrays, s: EpisodeState, action: int) -> StepResult:
    """Move, then hold the new cell for one step of T seconds; mutates ``s``."""
    old_cell, new_cell = s.cell, int(m.next_cell[s.cell, action])
    if new_cell < 0:
        raise ValueError(f"action {action} ({grid.ACTION_NAMES[action]}) is unavailable in cell {s.cell}")
    s.cell = new_cell
    harvested = np.zeros(m.n_ruavs)
    left = np.zeros(m.n_ruavs, dtype=bool)
    for i in range(m.n_ruavs):
        if not s.live[i]:
            continue
        pr = m.harvest_w[new_cell, i] if m.step_power_w is None else m.step_power_w[old_cell, action, i]
        after = min(m.capacity_wh, s.battery_wh[i] + (pr - m.consumption_w) * m.step_s / 3600.0)
        if after < m.reserve_wh:
            # Leaves at the interpolated crossing time; harvests only until then.
            dt = (s.battery_wh[i] - m.reserve_wh) / (m.consumption_w - pr) * 3600.0
            harvested[i] = pr * dt / 3600.0
            s.flying_time_s[i] = s.t_s + dt
            s.battery_wh[i] = m.reserve_wh
            s.live[i] = False
            left[i] = True
        else:
            harvested[i] = pr * m.step_s / 3600.0
            s.battery_wh[i] = after
    s.t_s += m.step_s
    reward = m.mu * harvested.sum() + m.nu * left.sum()
    return StepResult(action, new_cell, harvested, left, float(reward), s.done)


# ---------------------------------------------------------------- reference policies


def oracle_action(m: ModelArrays, s: EpisodeState) -> int:
    """One step towards the live rUAV with the most battery left (lowest index on ties); hover over it."""
    if not s.live.any():
        return grid.HOVER
    target = int(np.argmax(np.where(s.live, s.battery_wh, -np.inf)))
    tr, tc = divmod(int(m.ruav_cells[target]), m.cols)
    r, c = divmod(s.cell, m.cols)
    dr, dc = int(np.sign(tr - r)), int(np.sign(tc - c))
    return 3 * (dr + 1) + (dc + 1)


def no_charge_flying_time_s(m: ModelArrays, battery_wh) -> np.ndarray:
    """No power transfer: each rUAV flies (B0 - R) / Pc hours."""
    return (np.asarray(battery_wh, dtype=np.float64) - m.reserve_wh) / m.consumption_w * 3600.0
