"""The compiled episode engine: numba kernels for training, batch evaluation and replay (docs/model.md).

The dynamics are those of ``sim.model.step`` (the plain-Python twin), line for line: the tests step
both with the same actions and compare batteries, rewards and flying times. Nothing here assumes a
3 x 3 grid or three rUAVs: every size comes from ``sim.model.model_arrays(mission)``.

Randomness: a ``numpy.random.Generator`` is passed into the kernels (numba supports it and draws the
same stream as numpy). Only ``rng.random()`` is used inside, because numba's ``rng.integers`` is
about ten times slower; a uniform choice among ``k`` items is ``min(int(u * k), k - 1)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from companion import grid
from companion.errors import UserError
from sim.model import ModelArrays, model_arrays

# The grid's constants and its action rule, as numba sees them: module globals are folded into
# the compiled code as constants, and grid.action_of is plain arithmetic, compiled as it is.
HOVER = grid.HOVER
N_ACTIONS = grid.N_ACTIONS
_action_of = njit(cache=True, inline="always")(grid.action_of)

# Policy kinds understood by ``evaluate_kernel`` (no-charge needs no kernel: closed form).
KIND_GREEDY = 0
KIND_RANDOM = 1
KIND_STATIC = 2
KIND_ORACLE = 3


@dataclass(frozen=True)
class EngineArrays:
    """Everything the kernels need, precomputed once per mission."""

    m: ModelArrays
    harvest_w: np.ndarray  # float64 [cells, n]
    next_cell: np.ndarray  # int64 [cells, 9], -1 unavailable
    avail: np.ndarray  # int64 [cells, 9]: the available actions of each cell first, in index order
    n_avail: np.ndarray  # int64 [cells]
    level_pow: np.ndarray  # int64 [n]: levels^(n-1-i)
    cell_stride: int  # levels^n
    # float64 [cells, n]: what a live rUAV's battery changes by in one step over each cell (before the cap)
    delta_wh: np.ndarray
    step_harvest_wh: np.ndarray  # float64 [cells, n]: Pr * T / 3600


def engine_arrays(mission_or_arrays) -> EngineArrays:
    m = mission_or_arrays if isinstance(mission_or_arrays, ModelArrays) else model_arrays(mission_or_arrays)
    if m.step_power_w is not None:  # the kernels take the power of the new cell only
        raise UserError("transit: the hop between cells is modelled by `tuav simulate` (the reference step), not by "
                        "the compiled engine of evaluate and train; use the mission without its transit section")
    cells = m.n_cells
    avail = np.full((cells, grid.N_ACTIONS), -1, dtype=np.int64)
    n_avail = np.zeros(cells, dtype=np.int64)
    for c in range(cells):
        acts = np.flatnonzero(m.next_cell[c] >= 0)
        avail[c, : acts.size] = acts
        n_avail[c] = acts.size
    n = m.n_ruavs
    level_pow = np.array([m.levels ** (n - 1 - i) for i in range(n)], dtype=np.int64)
    hw = np.ascontiguousarray(m.harvest_w, dtype=np.float64)
    return EngineArrays(
        m=m, harvest_w=hw, next_cell=np.ascontiguousarray(m.next_cell, dtype=np.int64),
        avail=avail, n_avail=n_avail, level_pow=level_pow, cell_stride=m.levels**n,
        # Same expression as the twin: (pr - Pc) * T / 3600, so the floats agree bit for bit.
        delta_wh=(hw - m.consumption_w) * m.step_s / 3600.0,
        step_harvest_wh=hw * m.step_s / 3600.0,
    )


# ---------------------------------------------------------------- shared inner pieces


@njit(cache=True, inline="always")
def _level(battery_wh, level_wh, levels):
    """docs/model.md battery level of a live rUAV: min(levels - 1, floor(B / (capacity / levels)))."""
    lv = int(np.floor(battery_wh / level_wh))
    lv = min(lv, levels - 1)
    lv = max(lv, 0)
    return lv


@njit(cache=True, inline="always")
def _init_levels(battery, n, level_wh, levels, level_pow, lvl, thr):
    """Levels of a fresh episode (all live); returns their part of the state index.

    ``thr[i]``: a battery below it may have dropped a level (checked exactly by ``_level``). The
    loader guarantees Pr < Pc, so batteries only fall and levels only drop: this incremental
    bookkeeping replaces a division and a floor per rUAV per step.
    """
    lsum = 0
    for i in range(n):
        lv = _level(battery[i], level_wh, levels)
        lvl[i] = lv
        thr[i] = lv * level_wh * (1.0 + 1e-9)
        lsum += lv * level_pow[i]
    return lsum


@njit(cache=True, inline="always")
def _max_q(q, s):
    """Max of a masked Q row (unavailable actions hold -inf): nine branch-free maxima."""
    best = q[s, 0]
    for a in range(1, N_ACTIONS):
        best = max(best, q[s, a])
    return best


@njit(cache=True, inline="always")
def _greedy(q, s):
    """Argmax over available actions of a masked Q row; ties to hover when available, else the lowest index."""
    best = _max_q(q, s)
    if q[s, HOVER] == best:  # hover is -inf (never best) where it is unavailable
        return HOVER
    for a in range(N_ACTIONS):
        if q[s, a] == best:
            return a
    return HOVER  # unreachable: some action is available in every cell


@njit(cache=True, inline="always")
def _move(cell, battery, live, t_s, n, harvest_w, delta_wh, step_harvest_wh,
          capacity_wh, consumption_w, reserve_wh, flying_time_s, level_wh, levels, level_pow, lvl, thr):
    """One step at ``cell`` (already moved to); mutates the arrays.

    Returns (harvested_wh, n_left, change of the levels' part of the state index). Mirrors
    ``sim.model.step``: cap at capacity; below the reserve the rUAV leaves at the interpolated
    crossing time, harvests only until then, and counts as level 0.
    """
    harvested = 0.0
    n_left = 0
    dsum = 0
    for i in range(n):
        if not live[i]:
            continue
        after = battery[i] + delta_wh[cell, i]
        after = min(after, capacity_wh)
        if after < reserve_wh:
            pr = harvest_w[cell, i]
            dt = (battery[i] - reserve_wh) / (consumption_w - pr) * 3600.0
            harvested += pr * dt / 3600.0
            flying_time_s[i] = t_s + dt
            battery[i] = reserve_wh
            live[i] = False
            n_left += 1
            dsum -= lvl[i] * level_pow[i]
            lvl[i] = 0
        else:
            harvested += step_harvest_wh[cell, i]
            battery[i] = after
            if after < thr[i]:
                lv = _level(after, level_wh, levels)
                dsum += (lv - lvl[i]) * level_pow[i]
                lvl[i] = lv
                thr[i] = lv * level_wh * (1.0 + 1e-9)
    return harvested, n_left, dsum


@njit(cache=True, inline="always")
def _pick(u, k):
    j = int(u * k)
    return j if j < k else k - 1


# ---------------------------------------------------------------- training


@njit(cache=True)
def train_kernel(q, visits, eps, alpha_table, gamma, rng,
                 harvest_w, delta_wh, step_harvest_wh, next_cell, avail, n_avail, level_pow, cell_stride,
                 levels, capacity_wh, consumption_w, reserve_wh, init_lo_wh, init_hi_wh, step_s, mu, nu,
                 out_mean_flying_min):
    """Tabular Q-learning over ``len(eps)`` episodes; updates ``q`` and ``visits`` in place.

    ``q`` is masked: unavailable actions hold -inf (see ``mask_q``). ``eps[k]``: exploration rate
    of episode k. ``alpha_table[v]``: learning rate of the (v+1)-th update of a (state, action)
    pair, the last entry holding beyond the end; a one-entry table is a constant rate and then
    ``visits`` is left alone. Draws, in order: per episode n battery uniforms then one start-cell
    uniform; per step one uniform for the eps test when 0 < eps < 1, and one more for an
    exploratory action. Returns the number of steps.
    """
    n = harvest_w.shape[1]
    n_cells = harvest_w.shape[0]
    level_wh = capacity_wh / levels
    n_alpha = alpha_table.shape[0]
    alpha0 = alpha_table[0]
    battery = np.empty(n)
    live = np.empty(n, dtype=np.bool_)
    ft = np.empty(n)
    lvl = np.empty(n, dtype=np.int64)
    thr = np.empty(n)
    steps = 0
    for k in range(eps.shape[0]):
        e = eps[k]
        for i in range(n):
            battery[i] = init_lo_wh + (init_hi_wh - init_lo_wh) * rng.random()
            live[i] = True
        cell = _pick(rng.random(), n_cells)
        n_live = n
        t_s = 0.0
        lsum = _init_levels(battery, n, level_wh, levels, level_pow, lvl, thr)
        s = cell * cell_stride + lsum
        while n_live > 0:
            if e >= 1.0 or (e > 0.0 and rng.random() < e):
                a = avail[cell, _pick(rng.random(), n_avail[cell])]
            else:
                a = _greedy(q, s)
            cell = next_cell[cell, a]
            harvested, n_left, dsum = _move(cell, battery, live, t_s, n, harvest_w, delta_wh, step_harvest_wh,
                                            capacity_wh, consumption_w, reserve_wh, ft, level_wh, levels,
                                            level_pow, lvl, thr)
            t_s += step_s
            n_live -= n_left
            lsum += dsum
            reward = mu * harvested + nu * n_left
            s2 = cell * cell_stride + lsum
            # The step that ends the episode does not bootstrap.
            target = reward + gamma * _max_q(q, s2) if n_live > 0 else reward
            if n_alpha == 1:
                alpha = alpha0
            else:
                v = visits[s, a]
                alpha = alpha_table[v] if v < n_alpha else alpha_table[n_alpha - 1]
                visits[s, a] = v + 1
            q[s, a] = (1.0 - alpha) * q[s, a] + alpha * target
            s = s2
            steps += 1
        total = 0.0
        for i in range(n):
            total += ft[i]
        out_mean_flying_min[k] = total / n / 60.0
    return steps


# ---------------------------------------------------------------- evaluation


@njit(cache=True)
def evaluate_kernel(kind, q, battery0, start_cell, rng,
                    harvest_w, delta_wh, step_harvest_wh, next_cell, avail, n_avail, level_pow, cell_stride,
                    levels, capacity_wh, consumption_w, reserve_wh, step_s, centre_cell, ruav_cells, cols,
                    out_flying_min, out_harvested_wh):
    """Run one episode per row of ``battery0`` [E, n] from ``start_cell`` [E] under one policy.

    ``kind``: KIND_GREEDY (masked ``q``), KIND_RANDOM (one ``rng.random()`` per step), KIND_STATIC
    (centre cell, hover; ignores ``start_cell``) or KIND_ORACLE (``sim.model.oracle_action``).
    """
    n = harvest_w.shape[1]
    level_wh = capacity_wh / levels
    battery = np.empty(n)
    live = np.empty(n, dtype=np.bool_)
    ft = np.empty(n)
    lvl = np.empty(n, dtype=np.int64)
    thr = np.empty(n)
    for ep in range(battery0.shape[0]):
        for i in range(n):
            battery[i] = battery0[ep, i]
            live[i] = True
        cell = centre_cell if kind == KIND_STATIC else start_cell[ep]
        n_live = n
        t_s = 0.0
        total_harvest = 0.0
        lsum = _init_levels(battery, n, level_wh, levels, level_pow, lvl, thr)
        while n_live > 0:
            if kind == KIND_GREEDY:
                a = _greedy(q, cell * cell_stride + lsum)
            elif kind == KIND_RANDOM:
                a = avail[cell, _pick(rng.random(), n_avail[cell])]
            elif kind == KIND_STATIC:
                a = HOVER
            else:
                # One step towards the live rUAV with the most battery (lowest index on ties).
                target = -1
                best = -np.inf
                for i in range(n):
                    if live[i] and battery[i] > best:
                        best = battery[i]
                        target = i
                tc = ruav_cells[target]
                dr = np.sign(tc // cols - cell // cols)
                dc = np.sign(tc % cols - cell % cols)
                a = _action_of(dr, dc)
            cell = next_cell[cell, a]
            harvested, n_left, dsum = _move(cell, battery, live, t_s, n, harvest_w, delta_wh, step_harvest_wh,
                                            capacity_wh, consumption_w, reserve_wh, ft, level_wh, levels,
                                            level_pow, lvl, thr)
            lsum += dsum
            total_harvest += harvested
            t_s += step_s
            n_live -= n_left
        for i in range(n):
            out_flying_min[ep, i] = ft[i] / 60.0
        out_harvested_wh[ep] = total_harvest


@njit(cache=True)
def replay_kernel(actions, battery0, start_cell,
                  harvest_w, delta_wh, step_harvest_wh, next_cell, level_pow, cell_stride,
                  levels, capacity_wh, consumption_w, reserve_wh, step_s, mu, nu,
                  out_cell, out_state, out_battery, out_harvested, out_reward, out_flying_min):
    """Apply a given action sequence from one initial condition, recording every step.

    Stops when the episode ends or the actions run out; returns the number of steps taken, or
    -(k + 1) if action k is unavailable. ``out_state[k]`` is the state index after step k.
    """
    n = harvest_w.shape[1]
    level_wh = capacity_wh / levels
    battery = battery0.copy()
    live = np.ones(n, dtype=np.bool_)
    ft = np.full(n, np.nan)
    lvl = np.empty(n, dtype=np.int64)
    thr = np.empty(n)
    lsum = _init_levels(battery, n, level_wh, levels, level_pow, lvl, thr)
    cell = start_cell
    n_live = n
    t_s = 0.0
    k = 0
    while n_live > 0 and k < actions.shape[0]:
        nxt = next_cell[cell, actions[k]]
        if nxt < 0:
            return -(k + 1)
        cell = nxt
        harvested, n_left, dsum = _move(cell, battery, live, t_s, n, harvest_w, delta_wh, step_harvest_wh,
                                        capacity_wh, consumption_w, reserve_wh, ft, level_wh, levels,
                                        level_pow, lvl, thr)
        lsum += dsum
        t_s += step_s
        n_live -= n_left
        out_cell[k] = cell
        out_state[k] = cell * cell_stride + lsum
        out_battery[k] = battery
        out_harvested[k] = harvested
        out_reward[k] = mu * harvested + nu * n_left  # as in the training kernel
        k += 1
    for i in range(n):
        out_flying_min[i] = ft[i] / 60.0
    return k


# ---------------------------------------------------------------- Python entry points


def mask_q(ea: EngineArrays, q: np.ndarray) -> np.ndarray:
    """A copy of ``q`` with -inf at the unavailable actions: the kernels' working form."""
    return np.where(ea.next_cell[np.arange(q.shape[0]) // ea.cell_stride] >= 0, q, -np.inf)


def unmask_q(ea: EngineArrays, q_masked: np.ndarray) -> np.ndarray:
    """Back to a finite table (0 at the unavailable actions, which no policy takes) for the policy file."""
    return np.where(np.isfinite(q_masked), q_masked, 0.0)


def run_training(ea: EngineArrays, q: np.ndarray, visits: np.ndarray, eps: np.ndarray, alpha_table: np.ndarray,
                 gamma: float, rng: np.random.Generator, out_mean_flying_min: np.ndarray) -> int:
    m = ea.m
    return int(train_kernel(
        q, visits, np.ascontiguousarray(eps, dtype=np.float64), np.ascontiguousarray(alpha_table, dtype=np.float64),
        float(gamma), rng, ea.harvest_w, ea.delta_wh, ea.step_harvest_wh, ea.next_cell, ea.avail, ea.n_avail,
        ea.level_pow, ea.cell_stride, m.levels, m.capacity_wh, m.consumption_w, m.reserve_wh,
        m.init_lo_wh, m.init_hi_wh, m.step_s, m.mu, m.nu, out_mean_flying_min))


def run_evaluation(ea: EngineArrays, kind: int, q: np.ndarray | None, battery_wh: np.ndarray, start_cell: np.ndarray,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Returns (flying_time_min [E, n], harvested_wh [E])."""
    m = ea.m
    b0 = np.ascontiguousarray(battery_wh, dtype=np.float64)
    sc = np.ascontiguousarray(start_cell, dtype=np.int64)
    q = np.zeros((1, grid.N_ACTIONS)) if q is None else mask_q(ea, np.asarray(q, dtype=np.float64))
    ft = np.empty(b0.shape)
    hv = np.empty(b0.shape[0])
    centre = m.centre_cell
    evaluate_kernel(int(kind), np.ascontiguousarray(q, dtype=np.float64), b0, sc, rng,
                    ea.harvest_w, ea.delta_wh, ea.step_harvest_wh, ea.next_cell, ea.avail, ea.n_avail,
                    ea.level_pow, ea.cell_stride, m.levels, m.capacity_wh, m.consumption_w, m.reserve_wh, m.step_s,
                    centre, m.ruav_cells, m.cols, ft, hv)
    return ft, hv


def run_actions(ea: EngineArrays, battery_wh, start_cell: int, actions) -> dict[str, np.ndarray]:
    """The engine's dynamics under a given action sequence (for tests and step-by-step tools).

    Returns per-step ``cell``, ``state`` (after the step), ``battery_wh`` [steps, n],
    ``harvested_wh``, ``reward`` and the final ``flying_time_min`` [n] (NaN while still live).
    """
    m = ea.m
    acts = np.ascontiguousarray(actions, dtype=np.int64)
    k_max = acts.shape[0]
    cell = np.empty(k_max, dtype=np.int64)
    state = np.empty(k_max, dtype=np.int64)
    battery = np.empty((k_max, m.n_ruavs))
    harvested = np.empty(k_max)
    reward = np.empty(k_max)
    flying = np.empty(m.n_ruavs)
    b0 = np.ascontiguousarray(battery_wh, dtype=np.float64)
    k = replay_kernel(acts, b0, int(start_cell), ea.harvest_w, ea.delta_wh, ea.step_harvest_wh, ea.next_cell,
                      ea.level_pow, ea.cell_stride, m.levels, m.capacity_wh, m.consumption_w, m.reserve_wh,
                      m.step_s, m.mu, m.nu, cell, state, battery, harvested, reward, flying)
    if k < 0:
        raise ValueError(f"action {acts[-k - 1]} at step {-k - 1} is unavailable")
    return {"cell": cell[:k], "state": state[:k], "battery_wh": battery[:k], "harvested_wh": harvested[:k],
            "reward": reward[:k], "flying_time_min": flying}
