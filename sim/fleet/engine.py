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
KIND_NETWORK = 7  # a network policy (companion.network_policy's rule, compiled)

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

    @property
    def paper_shaped(self) -> bool:
        """One charger that never drops out, static rUAVs: today's model, computed with today's tables."""
        return self.n_chargers == 1 and not self.mobile and int(self.dropout_step[0]) == NEVER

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
                      fa.init_lo_wh, fa.init_hi_wh, fa.step_s / 3600.0]),
            np.array([fa.rows, fa.cols, fa.levels, fa.tour_dwell, int(fa.paper_shaped)], dtype=np.int64),
            *paper_tables(fa), np.ascontiguousarray(fa.pair_w[:, fa.ruav_cell0]))


def paper_tables(fa: FleetArrays) -> tuple[np.ndarray, np.ndarray]:
    """One charger, static rUAVs: ``sim.engine``'s per-cell tables, the same numpy expressions
    ((Pr - Pc) * T / 3600 and Pr * T / 3600), so the step is today's to the last bit. Else unused."""
    if not fa.paper_shaped:
        return np.zeros((1, 1)), np.zeros((1, 1))
    hw = np.ascontiguousarray(fa.pair_w[:, fa.ruav_cell0])
    return (hw - fa.consumption_w) * fa.step_s / 3600.0, hw * fa.step_s / 3600.0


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
def joint_available(cur, dropped, next_cell, ja, acts, new):
    """Is joint action ``ja`` available from charger cells ``cur``? Fills ``acts`` and ``new``.

    A charger that dropped out can only hover (its autopilot holds it; MODEL.md (D)). Not used in
    the hot loop (which has the same rule written out, see ``run_episode``).
    """
    k = cur.shape[0]
    x = ja
    for j in range(k - 1, -1, -1):
        acts[j] = x % 9
        x //= 9
    for j in range(k):
        if dropped[j] and acts[j] != 4:
            return False
        new[j] = next_cell[cur[j], acts[j]]
    return _joint_ok(cur, new)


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


@njit(cache=True, inline="always")
def _dist_key(cell, target, cols):
    """(Chebyshev, squared Euclidean) cell distance, as one comparable number."""
    dr = abs(cell // cols - target // cols)
    dc = abs(cell % cols - target % cols)
    return max(dr, dc) * 1_000_000 + dr * dr + dc * dc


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
#
# The step is written out in one loop, not split into helpers taking arrays: numba increfs and
# decrefs every array handed to an inlined helper, and with a dozen helpers that cost ten times
# the step itself (measured: 3 M against 30 M steps/s). Helpers below take scalars only.


@njit(cache=True)
def run_episode(kind, q, battery0, cells0, key, rng, actions, W,
                out_ft, rec, rec_ccell, rec_rcell, rec_battery, rec_harvest, rec_reward, rec_action,
                learn, eps, alpha_table, gamma, visits, net_params, net_sizes, rec_obs):
    """One episode from ``battery0`` [n] and charger cells ``cells0`` [K]; returns (steps, harvested_wh).

    Policies (``kind``): KIND_TABLE (greedy over the masked joint table ``q``, ties: all hover, else
    the lowest joint index), KIND_RANDOM, KIND_STATIC (hover over ``cells0``), KIND_LOWEST_FIRST,
    KIND_MOST_FIRST, KIND_TOUR, KIND_ACTIONS (replay ``actions``; returns -(k + 1) if action k is
    unavailable). ``out_ft`` [n] gets the flying times in seconds. With ``rec`` every step is
    recorded (cells after the step's moves, batteries at its end, harvest, reward, joint action).

    With ``learn`` (KIND_TABLE only): epsilon-greedy with ``eps`` (one uniform for the test when
    0 < eps < 1, one more for an exploratory joint move: ``sim.engine.train_kernel``'s draws) and
    the Q-learning update of ``q`` after every step (no bootstrap on the last step), the learning
    rate ``alpha_table[visits]`` as in ``sim.engine``.

    KIND_NETWORK: the MLP in ``net_params`` (flat: per layer W [in, out] row-major, then b [out]) with
    layer sizes ``net_sizes``, ReLU between layers, one head of 9 per charger, the joint move chosen
    as in ``companion.network_policy.choose_joint``; with ``eps`` > 0 epsilon-greedy (exploration
    as the random policy). With ``rec_obs`` of T + 1 rows the observation at each step's start (and
    after the last step) is recorded.
    """
    (pair_w, next_cell, avail, n_avail, ruav_cell0, mob_kind, path, path_len, every, walk_p, dropout_step,
     tour, tour_len, level_pow, cell_pow, action_pow, fp, ip, delta_tab, harv_tab, static_w) = W
    capacity_wh, consumption_w, reserve_wh, step_s, mu, nu = fp[0], fp[1], fp[2], fp[3], fp[4], fp[5]
    wh_per_w = fp[8]
    cols, levels, dwell, paper = ip[1], ip[2], ip[3], ip[4] != 0
    n = battery0.shape[0]
    k = cells0.shape[0]
    na = action_pow[0] * 9
    first_drop = dropout_step[0]
    for j in range(k):
        first_drop = min(first_drop, dropout_step[j])
    n_alpha = alpha_table.shape[0]
    level_wh = capacity_wh / levels
    cell_stride = 1
    for _ in range(n):
        cell_stride *= levels
    hover_ja = 0
    for _ in range(k):
        hover_ja = hover_ja * 9 + 4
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
    target = np.empty(k, dtype=np.int64)
    dropped = np.zeros(k, dtype=np.bool_)
    claimed = np.zeros(n, dtype=np.bool_)
    tour_pos = np.zeros(k, dtype=np.int64)
    dwell_count = np.zeros(k, dtype=np.int64)
    rows = ip[0]
    rs = max(1, rows - 1)
    cs = max(1, cols - 1)
    n_obs = 3 * k + 4 * n
    obs = np.zeros(n_obs)
    widest = 1
    for li in range(net_sizes.shape[0]):
        widest = max(widest, net_sizes[li])
    h_in = np.zeros(widest)
    h_out = np.zeros(widest)
    allowed = np.zeros(9, dtype=np.bool_)
    record_obs = rec_obs.shape[0] > 1
    if kind == KIND_TOUR:
        tour_start(cur, rcell, tour, tour_len, cols, tour_pos, dwell_count)
    lsum = init_levels(battery, level_wh, levels, level_pow, lvl, thr)
    n_live = n
    t = 0
    t_s = 0.0
    total = 0.0
    while n_live > 0:
        any_dropped = t >= first_drop
        if any_dropped:
            for j in range(k):
                dropped[j] = t >= dropout_step[j]
        s = 0
        # ---- the chargers' joint move
        explore = False
        if learn:
            s = cur[0] * cell_pow[0]
            for j in range(1, k):
                s += cur[j] * cell_pow[j]
            s = s * cell_stride + lsum
        if learn or kind == KIND_NETWORK:
            explore = eps >= 1.0 or (eps > 0.0 and rng.random() < eps)
        if kind == KIND_NETWORK or record_obs:
            # MODEL.md's observation (companion.network_policy.observation)
            for j in range(k):
                obs[3 * j] = (cur[j] // cols) / rs
                obs[3 * j + 1] = (cur[j] % cols) / cs
                obs[3 * j + 2] = 0.0 if dropped[j] else 1.0
            for i in range(n):
                obs[3 * k + 4 * i] = battery[i] / capacity_wh if live[i] else 0.0
                obs[3 * k + 4 * i + 1] = 1.0 if live[i] else 0.0
                obs[3 * k + 4 * i + 2] = (rcell[i] // cols) / rs
                obs[3 * k + 4 * i + 3] = (rcell[i] % cols) / cs
            if record_obs:
                rec_obs[t, :] = obs
        if kind == KIND_RANDOM or explore:
            # Uniform over the available joint moves: each live charger uniform over its on-grid
            # moves, redrawn until the joint move is available (rejection keeps it uniform). One
            # charger: exactly one draw, sim.engine's.
            while True:
                for j in range(k):
                    if dropped[j]:
                        acts[j] = 4
                    else:
                        c = cur[j]
                        acts[j] = avail[c, _pick(rng.random(), n_avail[c])]
                    new[j] = next_cell[cur[j], acts[j]]
                ok = True
                for i in range(k):
                    for j in range(i + 1, k):
                        if new[i] == new[j] or (new[i] == cur[j] and new[j] == cur[i]):
                            ok = False
                if ok:
                    break
        elif kind == KIND_TABLE:
            if not learn:
                s = cur[0] * cell_pow[0]
                for j in range(1, k):
                    s += cur[j] * cell_pow[j]
                s = s * cell_stride + lsum
            best = -np.inf
            best_a = hover_ja
            for a in range(na):
                v = q[s, a]
                if v > best:
                    if any_dropped:  # the masked row holds the rest of the rule; a dropped charger hovers
                        x = a
                        okd = True
                        for j in range(k - 1, -1, -1):
                            if dropped[j] and x % 9 != 4:
                                okd = False
                            x //= 9
                        if not okd:
                            continue
                    best = v
                    best_a = a
            if q[s, hover_ja] == best:
                best_a = hover_ja
            x = best_a
            for j in range(k - 1, -1, -1):
                acts[j] = x % 9
                x //= 9
            for j in range(k):
                new[j] = next_cell[cur[j], acts[j]]
        elif kind == KIND_NETWORK:
            for x in range(n_obs):
                h_in[x] = obs[x]
            off = 0
            n_layers = net_sizes.shape[0] - 1
            for li in range(n_layers):
                d_in = net_sizes[li]
                d_out = net_sizes[li + 1]
                for o in range(d_out):
                    h_out[o] = net_params[off + d_in * d_out + o]
                for x in range(d_in):
                    hx = h_in[x]
                    if hx != 0.0:
                        base = off + x * d_out
                        for o in range(d_out):
                            h_out[o] += hx * net_params[base + o]
                off += d_in * d_out + d_out
                for o in range(d_out):
                    h_in[o] = max(h_out[o], 0.0) if li < n_layers - 1 else h_out[o]
            # h_in[9j + a]: charger j's value of move a; the joint-move rule in index order
            for j in range(k):
                if dropped[j]:
                    acts[j] = 4
                    new[j] = cur[j]
                    continue
                best = -np.inf
                for a in range(9):
                    nc = next_cell[cur[j], a]
                    ok = nc >= 0
                    for o in range(k):
                        if o < j and (new[o] == nc or (nc == cur[o] and new[o] == cur[j])):
                            ok = False
                        if o > j and cur[o] == nc:
                            ok = False
                    allowed[a] = ok
                    if ok and h_in[9 * j + a] > best:
                        best = h_in[9 * j + a]
                best_a = 4
                if not (allowed[4] and h_in[9 * j + 4] == best):
                    for a in range(9):
                        if allowed[a] and h_in[9 * j + a] == best:
                            best_a = a
                            break
                acts[j] = best_a
                new[j] = next_cell[cur[j], best_a]
        elif kind == KIND_STATIC:
            for j in range(k):
                acts[j] = 4
                new[j] = cur[j]
        elif kind == KIND_ACTIONS:
            if t >= actions.shape[0]:
                return t, total
            x = actions[t]
            if x < 0 or x >= na:
                return -(t + 1), total
            for j in range(k - 1, -1, -1):
                acts[j] = x % 9
                x //= 9
            ok = True
            for j in range(k):
                if dropped[j] and acts[j] != 4:
                    ok = False
                new[j] = next_cell[cur[j], acts[j]]
                if new[j] < 0:
                    ok = False
            for i in range(k):
                for j in range(i + 1, k):
                    if new[i] == new[j] or (new[i] == cur[j] and new[j] == cur[i]):
                        ok = False
            if not ok:
                return -(t + 1), total
        else:
            # lowest-/most-battery-first and tour: a target cell per charger, then moves towards it.
            if kind == KIND_TOUR:
                for j in range(k):
                    target[j] = -1
                    if not dropped[j] and tour_len[j] > 0:
                        for _ in range(tour_len[j]):  # skip the rUAVs that left
                            if live[tour[j, tour_pos[j]]]:
                                target[j] = rcell[tour[j, tour_pos[j]]]
                                break
                            tour_pos[j] = (tour_pos[j] + 1) % tour_len[j]
                            dwell_count[j] = 0
            else:
                most = kind == KIND_MOST_FIRST
                for i in range(n):
                    claimed[i] = False
                for j in range(k):
                    target[j] = -1
                    if dropped[j]:
                        continue
                    ti = -1
                    best_b = 0.0
                    for i in range(n):
                        better = ti < 0 or (most and battery[i] > best_b) or (not most and battery[i] < best_b)
                        if live[i] and not claimed[i] and better:
                            best_b = battery[i]
                            ti = i
                    if ti >= 0:
                        claimed[ti] = True
                        target[j] = rcell[ti]
            # In index order, the move closest to the target (Chebyshev, then Euclidean; ties: the
            # lower action) among those on the grid, off the earlier chargers' new cells and the later
            # chargers' current cells, swapping with no earlier charger; hover is always among them (D).
            for j in range(k):
                best_a = 4
                if target[j] >= 0:
                    best_d = _dist_key(cur[j], target[j], cols)
                    for a in range(9):
                        nc = next_cell[cur[j], a]
                        if nc < 0:
                            continue
                        ok = True
                        for o in range(k):
                            if o < j and (new[o] == nc or (nc == cur[o] and new[o] == cur[j])):
                                ok = False
                            if o > j and cur[o] == nc:
                                ok = False
                        if not ok:
                            continue
                        d = _dist_key(nc, target[j], cols)
                        if d < best_d:
                            best_d = d
                            best_a = a
                acts[j] = best_a
                new[j] = next_cell[cur[j], best_a]
            if kind == KIND_TOUR:
                for j in range(k):  # hover `dwell` steps over the rUAV, the arrival step included (D)
                    if target[j] >= 0 and new[j] == target[j]:
                        dwell_count[j] += 1
                        if dwell_count[j] >= dwell:
                            dwell_count[j] = 0
                            tour_pos[j] = (tour_pos[j] + 1) % tour_len[j]
        ja = acts[0]
        for j in range(1, k):
            ja = ja * 9 + acts[j]
        for j in range(k):
            cur[j] = new[j]
        # ---- the rUAVs move (MODEL.md): index order, without the chargers' knowledge; gone ones
        # neither move nor block; a walk move off the grid or onto a live rUAV's cell is skipped.
        if any_mobile:
            for i in range(n):
                if not live[i]:
                    continue
                mk = mob_kind[i]
                if mk == MOB_PATH:
                    rcell[i] = path[i, (t // every[i]) % path_len[i]]
                elif mk == MOB_WALK and episode_uniform(key, t, i, 0) < walk_p[i]:
                    jj = _pick(episode_uniform(key, t, i, 1), 8)
                    nc = next_cell[rcell[i], jj if jj < 4 else jj + 1]  # the 8 neighbours: every move but hover
                    if nc >= 0:
                        for o in range(n):
                            if o != i and live[o] and rcell[o] == nc:
                                nc = -1
                                break
                    if nc >= 0:
                        rcell[i] = nc
        # ---- energy at everyone's cells. `paper` (one charger, static rUAVs): sim.engine's
        # precomputed per-cell changes, so the numbers are today's bit for bit. Otherwise the summed
        # power of the live chargers (index order) times T / 3600 (D: one multiplication, not a
        # division per rUAV; the two differ in the last bit only). Leaving as in sim.model.step.
        harvested = 0.0
        n_left = 0
        for i in range(n):
            if not live[i]:
                continue
            if paper:
                pr = pair_w[cur[0], rcell[i]]
                after = battery[i] + delta_tab[cur[0], i]
                step_harvest = harv_tab[cur[0], i]
            else:
                pr = 0.0
                if any_mobile:
                    for j in range(k):
                        if not dropped[j]:
                            pr += pair_w[cur[j], rcell[i]]
                else:  # static rUAVs: the same numbers from a [cells, n] table (one indirection less)
                    for j in range(k):
                        if not dropped[j]:
                            pr += static_w[cur[j], i]
                after = battery[i] + (pr - consumption_w) * wh_per_w
                step_harvest = pr * wh_per_w
            after = min(after, capacity_wh)
            if after < reserve_wh:
                dt = (battery[i] - reserve_wh) / (consumption_w - pr) * 3600.0
                harvested += pr * dt / 3600.0
                out_ft[i] = t_s + dt
                battery[i] = reserve_wh
                live[i] = False
                n_left += 1
                lsum -= lvl[i] * level_pow[i]
                lvl[i] = 0
            else:
                harvested += step_harvest
                battery[i] = after
                if after < thr[i]:
                    lv = _level(after, level_wh, levels)
                    lsum += (lv - lvl[i]) * level_pow[i]
                    lvl[i] = lv
                    thr[i] = lv * level_wh * (1.0 + 1e-9)
        t_s += step_s
        n_live -= n_left
        total += harvested
        reward = mu * harvested + nu * n_left
        if learn:
            s2 = cur[0] * cell_pow[0]
            for j in range(1, k):
                s2 += cur[j] * cell_pow[j]
            s2 = s2 * cell_stride + lsum
            if n_live > 0:
                next_dropped = False
                for j in range(k):
                    next_dropped = next_dropped or t + 1 >= dropout_step[j]
                best = -np.inf
                for a in range(na):
                    v = q[s2, a]
                    if v > best:
                        if next_dropped:
                            x = a
                            okd = True
                            for j in range(k - 1, -1, -1):
                                if t + 1 >= dropout_step[j] and x % 9 != 4:
                                    okd = False
                                x //= 9
                            if not okd:
                                continue
                        best = v
                target_q = reward + gamma * best
            else:
                target_q = reward  # the step that ends the episode: no bootstrap
            if n_alpha == 1:
                alpha = alpha_table[0]
            else:
                vv = visits[s, ja]
                alpha = alpha_table[vv] if vv < n_alpha else alpha_table[n_alpha - 1]
                visits[s, ja] = vv + 1
            q[s, ja] = (1.0 - alpha) * q[s, ja] + alpha * target_q
        if rec:
            rec_ccell[t, :] = cur
            rec_rcell[t, :] = rcell
            rec_battery[t, :] = battery
            rec_harvest[t] = harvested
            rec_reward[t] = reward
            rec_action[t] = ja
        t += 1
    if record_obs and t < rec_obs.shape[0]:
        for j in range(k):
            obs[3 * j] = (cur[j] // cols) / rs
            obs[3 * j + 1] = (cur[j] % cols) / cs
            obs[3 * j + 2] = 0.0 if t >= dropout_step[j] else 1.0
        for i in range(n):
            obs[3 * k + 4 * i] = 0.0
            obs[3 * k + 4 * i + 1] = 0.0
            obs[3 * k + 4 * i + 2] = (rcell[i] // cols) / rs
            obs[3 * k + 4 * i + 3] = (rcell[i] % cols) / cs
        rec_obs[t, :] = obs
    return t, total


@njit(cache=True)
def evaluate_kernel(kind, q, battery0, cells0, keys, rng, W, out_ft_min, out_harvested_wh, out_steps,
                    net_params, net_sizes):
    """``run_episode`` over rows of ``battery0`` [E, n], ``cells0`` [E, K], ``keys`` [E]."""
    n = battery0.shape[1]
    ft = np.empty(n)
    dummy2 = np.empty((1, 1), dtype=np.int64)
    dummyb = np.empty((1, 1))
    dummy1 = np.empty(1)
    dummya = np.empty(1, dtype=np.int64)
    for e in range(battery0.shape[0]):
        steps, harvested = run_episode(kind, q, battery0[e], cells0[e], keys[e], rng, dummya, W, ft, False,
                                       dummy2, dummy2, dummyb, dummy1, dummy1, dummya,
                                       False, 0.0, dummy1, 0.0, dummy2, net_params, net_sizes, dummyb)
        for i in range(n):
            out_ft_min[e, i] = ft[i] / 60.0
        out_harvested_wh[e] = harvested
        out_steps[e] = steps


@njit(cache=True)
def train_kernel(q, visits, eps, alpha_table, gamma, rng, listed_cells, W, out_mean_flying_min):
    """Joint tabular Q-learning over ``len(eps)`` episodes; updates ``q`` (masked) and ``visits`` in place.

    Draws per episode, in order: n battery uniforms, then (unless ``listed_cells`` [K] >= 0 gives the
    start cells) one uniform per charger choosing among the cells not yet taken, then, if any rUAV
    moves, one uniform for the episode key. For one charger with static rUAVs these are exactly
    ``sim.engine.train_kernel``'s draws, and so is the whole run (tests check the Q-table bit for bit).
    Returns the number of steps.
    """
    pair_w, ruav_cell0, mob_kind, fp = W[0], W[4], W[5], W[16]
    lo, hi = fp[6], fp[7]
    n = ruav_cell0.shape[0]
    k = listed_cells.shape[0]
    n_cells = pair_w.shape[0]
    any_mobile = False
    for i in range(n):
        if mob_kind[i] != MOB_STATIC:
            any_mobile = True
    battery = np.empty(n)
    cells0 = np.empty(k, dtype=np.int64)
    taken = np.zeros(n_cells, dtype=np.bool_)
    ft = np.empty(n)
    dummy2 = np.empty((1, 1), dtype=np.int64)
    dummyb = np.empty((1, 1))
    dummy1 = np.empty(1)
    dummya = np.empty(1, dtype=np.int64)
    no_params = np.zeros(1)
    no_sizes = np.zeros(1, dtype=np.int64)  # no network: layer sizes 0
    steps = 0
    for e in range(eps.shape[0]):
        for i in range(n):
            battery[i] = lo + (hi - lo) * rng.random()
        if listed_cells[0] >= 0:
            for j in range(k):
                cells0[j] = listed_cells[j]
        else:
            for c in range(n_cells):
                taken[c] = False
            for j in range(k):
                idx = _pick(rng.random(), n_cells - j)
                for c in range(n_cells):  # the idx-th cell not yet taken
                    if not taken[c]:
                        if idx == 0:
                            cells0[j] = c
                            taken[c] = True
                            break
                        idx -= 1
        key = np.uint64(0)
        if any_mobile:
            key = np.uint64(rng.random() * 9007199254740992.0)
        t, _ = run_episode(KIND_TABLE, q, battery, cells0, key, rng, dummya, W, ft, False,
                           dummy2, dummy2, dummyb, dummy1, dummy1, dummya, True, eps[e], alpha_table, gamma, visits,
                           no_params, no_sizes, dummyb)
        steps += t
        total = 0.0
        for i in range(n):
            total += ft[i]
        out_mean_flying_min[e] = total / n / 60.0
    return steps


def net_flat(weights) -> tuple[np.ndarray, np.ndarray]:
    """A network's weights as the kernels take them: flat parameters and layer sizes."""
    sizes = [weights[0].shape[0]] + [w.shape[1] for w in weights[0::2]]
    flat = np.concatenate([np.ascontiguousarray(w, dtype=np.float64).ravel() for w in weights])
    return flat, np.array(sizes, dtype=np.int64)


NO_NET = (np.zeros(1), np.zeros(1, dtype=np.int64))


@njit(cache=True)
def collect_kernel(net_params, net_sizes, eps, battery0, cells0, keys, rng, W, t_max, out_obs, out_action,
                   out_reward, out_done, out_steps, out_ft_min):
    """Episodes of a network policy with exploration ``eps``, their transitions written one after another:
    row r of ``out_obs`` is the observation before step r and ``out_obs[r + 1]`` after it (each episode
    takes its steps + 1 rows; ``out_done`` marks its last step). Returns the rows used."""
    n = battery0.shape[1]
    k = cells0.shape[1]
    ft = np.empty(n)
    n_obs = out_obs.shape[1]
    rcc = np.empty((t_max, k), dtype=np.int64)
    rrc = np.empty((t_max, n), dtype=np.int64)
    rb = np.empty((t_max, n))
    rh = np.empty(t_max)
    rr = np.empty(t_max)
    ra = np.empty(t_max, dtype=np.int64)
    robs = np.empty((t_max + 1, n_obs))
    dummy1 = np.empty(1)
    dummy2 = np.empty((1, 1), dtype=np.int64)
    dummya = np.empty(1, dtype=np.int64)
    row = 0
    for e in range(battery0.shape[0]):
        steps, _ = run_episode(KIND_NETWORK, np.zeros((1, 1)), battery0[e], cells0[e], keys[e], rng, dummya, W, ft,
                               True, rcc, rrc, rb, rh, rr, ra, False, eps, dummy1, 0.0, dummy2,
                               net_params, net_sizes, robs)
        for t in range(steps + 1):
            out_obs[row + t, :] = robs[t]
        for t in range(steps):
            out_action[row + t] = ra[t]
            out_reward[row + t] = rr[t]
            out_done[row + t] = t == steps - 1
        out_action[row + steps] = -1  # the row after an episode's last step starts no transition
        out_reward[row + steps] = 0.0
        out_done[row + steps] = True
        out_steps[e] = steps
        for i in range(n):
            out_ft_min[e, i] = ft[i] / 60.0
        row += steps + 1
    return row
