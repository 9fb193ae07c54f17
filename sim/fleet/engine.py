"""The fleet engine: numba kernels stepping K chargers and moving rUAVs (MODEL.md, "Fleets").

One engine for every mission: a one-charger mission with static rUAVs is a fleet of one, and this
engine gives it today's numbers to the last digit (tests/test_fleet_engine.py steps it beside
``sim.engine`` and ``sim.model``): the same float expressions in the same order, the same random
draws in the same order.

A step, in order (MODEL.md): the chargers' joint move is chosen from what they observe and applied
(it must be available: every charger on the grid, no two on one cell, no two swapping cells; a
charger that dropped out hovers); then the rUAVs move (paths, random walks), in index order,
without the chargers' knowledge; then every live rUAV's battery changes by the summed power of the
live chargers at everyone's new cells.

Randomness:
- the policy's own draws (``random``, exploration) come from a ``numpy.random.Generator`` passed in,
  ``rng.random()`` only, as in ``sim.engine``;
- the rUAVs' random walks come from the *episode's* stream: a counter-based generator (splitmix64 of
  the episode key, the step and the rUAV), so a walk is a function of the episode alone and common
  random numbers pair policies however many draws each policy makes.

Joint indices: the chargers' joint cell ``sum_k c_k * cells^(K-1-k)`` and joint action
``sum_k a_k * 9^(K-1-k)``; for K = 1 both are today's cell and action.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from companion import grid

# Policy kinds of the episode kernel (no-charge is closed form, see sim.fleet.evaluate).
KIND_TABLE = 0  # greedy over a joint Q-table
KIND_RANDOM = 1
KIND_STATIC = 2  # hover all episode over the start cells given (static or best-static cells)
KIND_LOWEST_FIRST = 3
KIND_MOST_FIRST = 4
KIND_TOUR = 5
KIND_ACTIONS = 6  # replay a given joint-action sequence

MOB_STATIC = 0
MOB_PATH = 1
MOB_WALK = 2

NEVER = np.iinfo(np.int64).max  # a charger that never drops out
JOINT_HOVER_OF = {1: 4, 2: 40, 3: 364}  # sum_k 4 * 9^k; only for documentation and tests


@dataclass(frozen=True)
class FleetArrays:
    """A mission reduced to the numbers the fleet kernels need (see ``fleet_arrays``)."""

    rows: int
    cols: int
    n_chargers: int
    n_ruavs: int
    levels: int
    capacity_wh: float
    consumption_w: float
    reserve_wh: float
    init_lo_wh: float
    init_hi_wh: float
    step_s: float
    mu: float
    nu: float
    pair_w: np.ndarray  # float64 [cells, cells]: Friis power from a charger cell to an rUAV cell
    next_cell: np.ndarray  # int64 [cells, 9], -1 unavailable
    avail: np.ndarray  # int64 [cells, 9]: available actions first, in index order
    n_avail: np.ndarray  # int64 [cells]
    ruav_cell0: np.ndarray  # int64 [n]
    mob_kind: np.ndarray  # int64 [n]
    path: np.ndarray  # int64 [n, Lmax]
    path_len: np.ndarray  # int64 [n]
    every: np.ndarray  # int64 [n]
    walk_p: np.ndarray  # float64 [n]
    dropout_step: np.ndarray  # int64 [K]: first step without power (NEVER: never)
    static_cells: np.ndarray  # int64 [K]: the `static` baseline's cells
    best_static_cells: np.ndarray  # int64 [K]
    tour: np.ndarray  # int64 [K, n]: rUAV indices in tour order, -1 padded
    tour_len: np.ndarray  # int64 [K]
    tour_dwell: int
    level_pow: np.ndarray  # int64 [n]: levels^(n-1-i)
    cell_pow: np.ndarray  # int64 [K]: cells^(K-1-k)
    action_pow: np.ndarray  # int64 [K]: 9^(K-1-k)

    @property
    def n_cells(self) -> int:
        return self.rows * self.cols

    @property
    def n_joint_actions(self) -> int:
        return grid.N_ACTIONS**self.n_chargers

    @property
    def cell_stride(self) -> int:
        return self.levels**self.n_ruavs

    @property
    def n_table_states(self) -> int:
        """Joint charger cells x levels (ordered tuples, shared cells included: a simple index)."""
        return self.n_cells**self.n_chargers * self.cell_stride

    @property
    def table_bytes(self) -> int:
        return self.n_table_states * self.n_joint_actions * 8

    @property
    def mobile(self) -> bool:
        return bool((self.mob_kind != MOB_STATIC).any())

    def max_steps(self) -> int:
        """An upper bound on an episode's length: the slowest drain (all chargers at their best), full to reserve."""
        slowest_w = self.consumption_w - self.max_power_w
        return int(np.ceil((self.capacity_wh - self.reserve_wh) / slowest_w * 3600.0 / self.step_s)) + 2

    max_power_w: float = 0.0


def pair_power_table(mission) -> np.ndarray:
    """float64 [cells, cells]: power an rUAV at cell q receives from one charger over cell c.

    The same expression as ``companion.power.harvest_power_table`` (column q is that table's column
    for an rUAV at q, bit for bit), so a one-charger static mission sees today's powers.
    """
    from companion.power import received_power_w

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


def fleet_arrays(mission) -> FleetArrays:
    from companion.mission import max_summed_power_w
    from sim.fleet import baselines

    g, b = mission.grid, mission.battery
    cells = g.n_cells
    k = mission.n_chargers
    n = mission.n_ruavs
    nxt = grid.transition_table(g.rows, g.cols)
    avail = np.full((cells, grid.N_ACTIONS), -1, dtype=np.int64)
    n_avail = np.zeros(cells, dtype=np.int64)
    for c in range(cells):
        acts = np.flatnonzero(nxt[c] >= 0)
        avail[c, : acts.size] = acts
        n_avail[c] = acts.size
    kinds = {"static": MOB_STATIC, "path": MOB_PATH, "random_walk": MOB_WALK}
    mobs = [mission.mobility(i) for i in range(n)]
    lmax = max(1, *(len(m.path) for m in mobs))
    path = np.zeros((n, lmax), dtype=np.int64)
    path_len = np.ones(n, dtype=np.int64)
    for i, m in enumerate(mobs):
        if m.kind == "path":
            path[i, : len(m.path)] = [r * g.cols + c for r, c in m.path]
            path_len[i] = len(m.path)
        else:
            path[i, 0] = mission.ruav_cell_indices[i]
    drop = mission.chargers.dropout_steps or (None,) * k
    pw = pair_power_table(mission)
    ruav0 = np.array(mission.ruav_cell_indices, dtype=np.int64)
    best = baselines.best_static_cells(pw, ruav0, k)
    listed = mission.chargers.static_cells
    if listed is not None:
        static = np.array([r * g.cols + c for r, c in listed], dtype=np.int64)
    elif k == 1:
        static = np.array([(g.rows // 2) * g.cols + g.cols // 2], dtype=np.int64)  # the paper's: centre cell
    else:
        static = best.copy()
    tour, tour_len = baselines.tours(ruav0, g.cols, k)
    return FleetArrays(
        rows=g.rows, cols=g.cols, n_chargers=k, n_ruavs=n, levels=b.levels,
        capacity_wh=b.capacity_wh, consumption_w=b.consumption_w, reserve_wh=b.reserve_wh,
        init_lo_wh=b.init_range_wh[0], init_hi_wh=b.init_range_wh[1], step_s=mission.step_s,
        mu=mission.reward.mu, nu=mission.reward.nu, pair_w=np.ascontiguousarray(pw), next_cell=nxt,
        avail=avail, n_avail=n_avail, ruav_cell0=ruav0,
        mob_kind=np.array([kinds[m.kind] for m in mobs], dtype=np.int64), path=path, path_len=path_len,
        every=np.array([m.every for m in mobs], dtype=np.int64),
        walk_p=np.array([m.p for m in mobs], dtype=np.float64),
        dropout_step=np.array([NEVER if s is None else s for s in drop], dtype=np.int64),
        static_cells=static, best_static_cells=best, tour=tour, tour_len=tour_len,
        tour_dwell=mission.chargers.tour_dwell,
        level_pow=np.array([b.levels ** (n - 1 - i) for i in range(n)], dtype=np.int64),
        cell_pow=np.array([cells ** (k - 1 - j) for j in range(k)], dtype=np.int64),
        action_pow=np.array([9 ** (k - 1 - j) for j in range(k)], dtype=np.int64),
        max_power_w=max_summed_power_w(mission),
    )


def kernel_args(fa: FleetArrays) -> tuple:
    """The mission's arrays and numbers in the order the kernels take them (``W``)."""
    return (fa.pair_w, fa.next_cell, fa.avail, fa.n_avail, fa.ruav_cell0, fa.mob_kind, fa.path, fa.path_len,
            fa.every, fa.walk_p, fa.dropout_step, fa.tour, fa.tour_len, fa.level_pow, fa.cell_pow, fa.action_pow,
            np.array([fa.capacity_wh, fa.consumption_w, fa.reserve_wh, fa.step_s, fa.mu, fa.nu,
                      fa.init_lo_wh, fa.init_hi_wh]),
            np.array([fa.rows, fa.cols, fa.levels, fa.tour_dwell], dtype=np.int64))


# ---------------------------------------------------------------- the episode's own random stream


@njit(cache=True, inline="always")
def _splitmix(x):
    x = (x + np.uint64(0x9E3779B97F4A7C15)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    x = ((x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    x = ((x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    return x ^ (x >> np.uint64(31))


@njit(cache=True, inline="always")
def episode_uniform(key, t, i, j):
    """U[0, 1) that depends only on (episode key, step t, rUAV i, draw j): the rUAVs' mobility stream."""
    x = _splitmix(np.uint64(key) ^ _splitmix(np.uint64(((t * 4096 + i) * 4) + j)))
    return float(x >> np.uint64(11)) * (1.0 / 9007199254740992.0)


# ---------------------------------------------------------------- shared inner pieces


@njit(cache=True, inline="always")
def _pick(u, k):
    j = int(u * k)
    return j if j < k else k - 1


@njit(cache=True, inline="always")
def _level(battery_wh, level_wh, levels):
    lv = int(np.floor(battery_wh / level_wh))
    lv = min(lv, levels - 1)
    lv = max(lv, 0)
    return lv


@njit(cache=True)
def _joint_ok(cur, new):
    """A joint move is available: all on the grid, no shared cell after it, no two chargers swapping."""
    k = cur.shape[0]
    for i in range(k):
        if new[i] < 0:
            return False
        for j in range(i + 1, k):
            if new[i] == new[j]:
                return False
            if new[i] == cur[j] and new[j] == cur[i]:
                return False
    return True


@njit(cache=True)
def decode_joint(ja, k, out):
    """Joint action index -> per-charger actions (charger 0 most significant)."""
    for j in range(k - 1, -1, -1):
        out[j] = ja % 9
        ja //= 9


@njit(cache=True)
def joint_available(cur, dropped, next_cell, ja, acts, new):
    """Is joint action ``ja`` available from charger cells ``cur``? Fills ``acts`` and ``new``.

    A charger that dropped out can only hover (its autopilot holds it; MODEL.md (D)).
    """
    k = cur.shape[0]
    decode_joint(ja, k, acts)
    for j in range(k):
        if dropped[j] and acts[j] != 4:
            return False
        new[j] = next_cell[cur[j], acts[j]]
    return _joint_ok(cur, new)


@njit(cache=True)
def _move_ruavs(t, key, rcell, live, mob_kind, path, path_len, every, walk_p, next_cell, any_mobile):
    """rUAV mobility at the start of step ``t`` (MODEL.md): index order; gone rUAVs neither move nor block."""
    if not any_mobile:
        return
    n = rcell.shape[0]
    for i in range(n):
        if not live[i]:
            continue
        kind = mob_kind[i]
        if kind == MOB_PATH:
            rcell[i] = path[i, (t // every[i]) % path_len[i]]
        elif kind == MOB_WALK and episode_uniform(key, t, i, 0) < walk_p[i]:
            j = _pick(episode_uniform(key, t, i, 1), 8)
            a = j if j < 4 else j + 1  # the 8 neighbours: every move but hover
            nc = next_cell[rcell[i], a]
            if nc >= 0:
                for o in range(n):
                    if o != i and live[o] and rcell[o] == nc:
                        nc = -1
                        break
                if nc >= 0:
                    rcell[i] = nc


@njit(cache=True)
def _energy(ccell, dropped, rcell, battery, live, ft, t_s, pair_w, capacity_wh, consumption_w, reserve_wh, step_s,
            level_wh, levels, level_pow, lvl, thr):
    """Energy of one step at everyone's cells; mutates the arrays. Returns (harvested_wh, n_left, dsum).

    The float expressions of ``sim.model.step`` in its order; the summed power of one charger is
    ``0.0 + Pr``, i.e. Pr exactly.
    """
    harvested = 0.0
    n_left = 0
    dsum = 0
    k = ccell.shape[0]
    for i in range(battery.shape[0]):
        if not live[i]:
            continue
        pr = 0.0
        for j in range(k):
            if not dropped[j]:
                pr += pair_w[ccell[j], rcell[i]]
        after = battery[i] + (pr - consumption_w) * step_s / 3600.0
        after = min(after, capacity_wh)
        if after < reserve_wh:
            dt = (battery[i] - reserve_wh) / (consumption_w - pr) * 3600.0
            harvested += pr * dt / 3600.0
            ft[i] = t_s + dt
            battery[i] = reserve_wh
            live[i] = False
            n_left += 1
            dsum -= lvl[i] * level_pow[i]
            lvl[i] = 0
        else:
            harvested += pr * step_s / 3600.0
            battery[i] = after
            if after < thr[i]:
                lv = _level(after, level_wh, levels)
                dsum += (lv - lvl[i]) * level_pow[i]
                lvl[i] = lv
                thr[i] = lv * level_wh * (1.0 + 1e-9)
    return harvested, n_left, dsum


@njit(cache=True)
def init_levels(battery, level_wh, levels, level_pow, lvl, thr):
    """Levels of a fresh episode (all live); returns their part of the state index (see sim.engine)."""
    lsum = 0
    for i in range(battery.shape[0]):
        lv = _level(battery[i], level_wh, levels)
        lvl[i] = lv
        thr[i] = lv * level_wh * (1.0 + 1e-9)
        lsum += lv * level_pow[i]
    return lsum


@njit(cache=True)
def joint_cell(ccell, cell_pow):
    s = 0
    for j in range(ccell.shape[0]):
        s += ccell[j] * cell_pow[j]
    return s


@njit(cache=True)
def greedy_joint(q, s, cur, dropped, any_dropped, next_cell, acts, new):
    """Argmax of a masked joint Q row over available joint moves; ties: all hover, else the lowest index.

    Unavailable joint moves hold -inf in ``q`` (``mask_table``); a dropped-out charger restricts the
    row further (it can only hover), checked here.
    """
    na = q.shape[1]
    k = cur.shape[0]
    hover = 0
    for j in range(k):
        hover = hover * 9 + 4
    best = -np.inf
    best_a = -1
    for a in range(na):
        v = q[s, a]
        if v > best:
            if any_dropped and not joint_available(cur, dropped, next_cell, a, acts, new):
                continue
            best = v
            best_a = a
    if best_a < 0:  # every available move is -inf: cannot happen for a finite table
        return hover
    if q[s, hover] == best and (not any_dropped or joint_available(cur, dropped, next_cell, hover, acts, new)):
        return hover
    return best_a


@njit(cache=True)
def max_joint(q, s, cur, dropped, any_dropped, next_cell, acts, new):
    na = q.shape[1]
    best = -np.inf
    for a in range(na):
        v = q[s, a]
        if v > best:
            if any_dropped and not joint_available(cur, dropped, next_cell, a, acts, new):
                continue
            best = v
    return best


@njit(cache=True)
def random_joint(rng, cur, dropped, next_cell, avail, n_avail, acts, new):
    """Uniform over the available joint moves: each live charger uniform over its on-grid moves,
    redrawn until the joint move is available (rejection keeps it uniform). One charger: one draw."""
    k = cur.shape[0]
    while True:
        for j in range(k):
            if dropped[j]:
                acts[j] = 4
            else:
                c = cur[j]
                acts[j] = avail[c, _pick(rng.random(), n_avail[c])]
            new[j] = next_cell[cur[j], acts[j]]
        if _joint_ok(cur, new):
            ja = 0
            for j in range(k):
                ja = ja * 9 + acts[j]
            return ja


@njit(cache=True)
def _dist_key(cell, target, cols):
    """(Chebyshev, squared Euclidean) cell distance, as one comparable number."""
    dr = abs(cell // cols - target // cols)
    dc = abs(cell % cols - target % cols)
    return max(dr, dc) * 1_000_000 + dr * dr + dc * dc


@njit(cache=True)
def _toward(j, target_cell, cur, new, next_cell, cols):
    """Charger j's available move closest to ``target_cell`` given the earlier chargers' new cells.

    Available here: on the grid, not an earlier charger's new cell, not a later charger's current
    cell (it may hover), no swap with an earlier charger. Hover is always among them (D). Ties: the
    lower action index.
    """
    k = cur.shape[0]
    best_a = 4
    best = _dist_key(cur[j], target_cell, cols) if target_cell >= 0 else 0
    if target_cell < 0:
        return 4
    for a in range(9):
        nc = next_cell[cur[j], a]
        if nc < 0:
            continue
        ok = True
        for o in range(k):
            if o < j and (new[o] == nc or (nc == cur[o] and new[o] == cur[j])) or o > j and cur[o] == nc:
                ok = False
        if not ok:
            continue
        d = _dist_key(nc, target_cell, cols)
        if d < best or (d == best and a < best_a):
            best = d
            best_a = a
    return best_a


@njit(cache=True)
def claim_joint(most, cur, dropped, battery, live, rcell, next_cell, cols, claimed, acts, new):
    """lowest-/most-battery-first: chargers in index order claim the live rUAV with the lowest / highest
    battery no earlier charger claimed (ties: lower index) and move towards it; nothing to claim: hover."""
    k = cur.shape[0]
    n = battery.shape[0]
    for i in range(n):
        claimed[i] = False
    ja = 0
    for j in range(k):
        target = -1
        if not dropped[j]:
            best = 0.0
            for i in range(n):
                better = target < 0 or (most and battery[i] > best) or (not most and battery[i] < best)
                if live[i] and not claimed[i] and better:
                    best = battery[i]
                    target = i
        if target >= 0:
            claimed[target] = True
            acts[j] = _toward(j, rcell[target], cur, new, next_cell, cols)
        else:
            acts[j] = 4
        new[j] = next_cell[cur[j], acts[j]]
        ja = ja * 9 + acts[j]
    return ja


@njit(cache=True)
def tour_joint(cur, dropped, live, rcell, tour, tour_len, tour_pos, dwell_count, dwell, next_cell, cols, acts, new):
    """tour: each charger heads for its tour's current rUAV (skipping rUAVs that left) and, once over
    it, hovers ``dwell`` steps (the arrival step included, D) before heading for the next."""
    k = cur.shape[0]
    ja = 0
    for j in range(k):
        acts[j] = 4
        target = -1
        if not dropped[j] and tour_len[j] > 0:
            for _ in range(tour_len[j]):
                if live[tour[j, tour_pos[j]]]:
                    target = tour[j, tour_pos[j]]
                    break
                tour_pos[j] = (tour_pos[j] + 1) % tour_len[j]
                dwell_count[j] = 0
        if target >= 0:
            acts[j] = _toward(j, rcell[target], cur, new, next_cell, cols)
        new[j] = next_cell[cur[j], acts[j]]
        if target >= 0 and new[j] == rcell[target]:
            dwell_count[j] += 1
            if dwell_count[j] >= dwell:
                dwell_count[j] = 0
                tour_pos[j] = (tour_pos[j] + 1) % tour_len[j]
        ja = ja * 9 + acts[j]
    return ja


@njit(cache=True)
def tour_start(cur, rcell, tour, tour_len, cols, tour_pos, dwell_count):
    """Each charger starts its tour at the rUAV nearest its start cell (Chebyshev; ties: tour order) (D)."""
    for j in range(cur.shape[0]):
        tour_pos[j] = 0
        dwell_count[j] = 0
        best = 1 << 40
        for p in range(tour_len[j]):
            d = _dist_key(cur[j], rcell[tour[j, p]], cols)
            if d < best:
                best = d
                tour_pos[j] = p


# ---------------------------------------------------------------- one episode, any policy


@njit(cache=True)
def run_episode(kind, q, battery0, cells0, key, rng, actions, W,
                out_ft, rec, rec_ccell, rec_rcell, rec_battery, rec_harvest, rec_reward, rec_action):
    """One episode from ``battery0`` [n] and charger cells ``cells0`` [K]; returns (steps, harvested_wh).

    ``out_ft`` [n] gets the flying times in seconds. With ``rec`` every step is recorded (cells after
    the step's moves, batteries at its end, harvest, reward, joint action). ``actions``: the joint
    actions of KIND_ACTIONS; returns steps -(k + 1) if action k is unavailable.
    """
    (pair_w, next_cell, avail, n_avail, ruav_cell0, mob_kind, path, path_len, every, walk_p, dropout_step,
     tour, tour_len, level_pow, cell_pow, action_pow, fp, ip) = W
    capacity_wh, consumption_w, reserve_wh, step_s, mu, nu = fp[0], fp[1], fp[2], fp[3], fp[4], fp[5]
    cols, levels, dwell = ip[1], ip[2], ip[3]
    n = battery0.shape[0]
    k = cells0.shape[0]
    level_wh = capacity_wh / levels
    cell_stride = 1
    for _ in range(n):
        cell_stride *= levels
    any_mobile = False
    for i in range(n):
        if mob_kind[i] != MOB_STATIC:
            any_mobile = True
    battery = battery0.copy()
    live = np.ones(n, dtype=np.bool_)
    for i in range(n):
        out_ft[i] = np.nan
    lvl = np.empty(n, dtype=np.int64)
    thr = np.empty(n)
    rcell = ruav_cell0.copy()
    cur = cells0.copy()
    new = np.empty(k, dtype=np.int64)
    acts = np.empty(k, dtype=np.int64)
    dropped = np.zeros(k, dtype=np.bool_)
    claimed = np.zeros(n, dtype=np.bool_)
    tour_pos = np.zeros(k, dtype=np.int64)
    dwell_count = np.zeros(k, dtype=np.int64)
    tour_start(cur, rcell, tour, tour_len, cols, tour_pos, dwell_count)
    lsum = init_levels(battery, level_wh, levels, level_pow, lvl, thr)
    n_live = n
    t = 0
    total = 0.0
    while n_live > 0:
        any_dropped = False
        for j in range(k):
            dropped[j] = t >= dropout_step[j]
            any_dropped = any_dropped or dropped[j]
        if kind == KIND_TABLE:
            s = joint_cell(cur, cell_pow) * cell_stride + lsum
            ja = greedy_joint(q, s, cur, dropped, any_dropped, next_cell, acts, new)
            decode_joint(ja, k, acts)
            for j in range(k):
                new[j] = next_cell[cur[j], acts[j]]
        elif kind == KIND_RANDOM:
            ja = random_joint(rng, cur, dropped, next_cell, avail, n_avail, acts, new)
        elif kind == KIND_STATIC:
            ja = 0
            for j in range(k):
                acts[j] = 4
                new[j] = cur[j]
                ja = ja * 9 + 4
        elif kind == KIND_LOWEST_FIRST or kind == KIND_MOST_FIRST:
            ja = claim_joint(kind == KIND_MOST_FIRST, cur, dropped, battery, live, rcell, next_cell, cols, claimed,
                             acts, new)
        elif kind == KIND_TOUR:
            ja = tour_joint(cur, dropped, live, rcell, tour, tour_len, tour_pos, dwell_count, dwell, next_cell, cols,
                            acts, new)
        else:
            if t >= actions.shape[0]:
                return t, total
            ja = actions[t]
            if ja < 0 or ja >= action_pow[0] * 9 or not joint_available(cur, dropped, next_cell, ja, acts, new):
                return -(t + 1), total
        for j in range(k):
            cur[j] = new[j]
        _move_ruavs(t, key, rcell, live, mob_kind, path, path_len, every, walk_p, next_cell, any_mobile)
        harvested, n_left, dsum = _energy(cur, dropped, rcell, battery, live, out_ft, t * step_s, pair_w,
                                          capacity_wh, consumption_w, reserve_wh, step_s, level_wh, levels,
                                          level_pow, lvl, thr)
        lsum += dsum
        n_live -= n_left
        total += harvested
        if rec:
            rec_ccell[t, :] = cur
            rec_rcell[t, :] = rcell
            rec_battery[t, :] = battery
            rec_harvest[t] = harvested
            rec_reward[t] = mu * harvested + nu * n_left
            rec_action[t] = ja
        t += 1
    return t, total


@njit(cache=True)
def evaluate_kernel(kind, q, battery0, cells0, keys, rng, W, out_ft_min, out_harvested_wh, out_steps):
    """``run_episode`` over rows of ``battery0`` [E, n], ``cells0`` [E, K], ``keys`` [E]."""
    n = battery0.shape[1]
    ft = np.empty(n)
    dummy2 = np.empty((1, 1), dtype=np.int64)
    dummyb = np.empty((1, 1))
    dummy1 = np.empty(1)
    dummya = np.empty(1, dtype=np.int64)
    for e in range(battery0.shape[0]):
        steps, harvested = run_episode(kind, q, battery0[e], cells0[e], keys[e], rng, dummya, W, ft, False,
                                       dummy2, dummy2, dummyb, dummy1, dummy1, dummya)
        for i in range(n):
            out_ft_min[e, i] = ft[i] / 60.0
        out_harvested_wh[e] = harvested
        out_steps[e] = steps
