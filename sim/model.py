"""The model of docs/model.md as plain Python: one episode step, readable top to bottom.

This is the reference ("Python twin") of the compiled engine: the compiled kernels are tested
against it step by step. ``tuav simulate`` and the Gymnasium env step through it too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion import grid
from companion.errors import UserError
from sim.hover_power import expected_harvest_power_table
from sim.transit_power import step_power_table

# The reference policies (docs/model.md, "Reference policies"), by the names the CLI and the evaluator take.
POLICY_NAMES = ("random", "static", "oracle", "no-charge")


@dataclass(frozen=True)
class ModelArrays:
    """A mission reduced to the numbers the dynamics need (rUAV positions are constant)."""

    rows: int
    cols: int
    n_ruavs: int
    levels: int
    harvest_w: np.ndarray  # float64 [cells, n_ruavs]: Pr for each charger cell and rUAV (its expectation
    # over the mission's hover error, if it has one: sim/hover_power.py)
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
    ruav_cells: np.ndarray  # int64 [n_ruavs] cell index of each rUAV
    # float64 [cells, 9, n_ruavs]: the mean power over a step from a cell with an action, the hop
    # included (the mission's transit term, sim/transit_power.py); None: the charger moves at once
    step_power_w: np.ndarray | None = None

    @property
    def n_cells(self) -> int:
        return self.rows * self.cols

    @property
    def n_states(self) -> int:
        return grid.n_states(self.n_cells, self.n_ruavs, self.levels)


def longest_episode_s(m: ModelArrays) -> float:
    """Vehicle seconds of the longest episode the model allows (the slowest drain): a full battery,
    the charger over that rUAV all along."""
    slowest_w = m.consumption_w - float(m.harvest_w.max())
    return (m.capacity_wh - m.reserve_wh) / slowest_w * 3600.0


def model_arrays(mission) -> ModelArrays:
    g, b = mission.grid, mission.battery
    harvest_w = expected_harvest_power_table(mission)
    if mission.hover_error is not None and harvest_w.max() >= b.consumption_w:  # the loader checked the nominal
        raise UserError(f"{mission.source}: hover_error: the expected overhead power {harvest_w.max():.3g} W must be "
                        f"below battery.consumption_w ({b.consumption_w} W), or the episode never ends")
    next_cell = grid.transition_table(g.rows, g.cols)
    return ModelArrays(
        rows=g.rows, cols=g.cols, n_ruavs=mission.n_ruavs, levels=b.levels,
        harvest_w=harvest_w,
        next_cell=next_cell,
        capacity_wh=b.capacity_wh, consumption_w=b.consumption_w, reserve_wh=b.reserve_wh,
        init_lo_wh=b.init_range_wh[0], init_hi_wh=b.init_range_wh[1],
        step_s=mission.step_s, mu=mission.reward.mu, nu=mission.reward.nu,
        centre_cell=grid.centre_cell(g.rows, g.cols),
        ruav_cells=np.array(mission.ruav_cell_indices, dtype=np.int64),
        step_power_w=step_power_table(mission, harvest_w, next_cell),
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
