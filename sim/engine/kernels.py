"""The compiled engine: numba kernels stepping every mission (docs/model.md; fleets: docs/fleets.md).

One engine, one arrays type (``sim.model.reference.ModelArrays``, handed to the kernels as the named
tuple ``EngineArgs``), two loops over the same rules:

- ``run_episode`` steps any mission: K chargers under the joint-move rule, moving rUAVs, chargers
  that drop out, every policy (greedy over a joint table, random, static, lowest-/most-battery-first,
  tour, a replayed action sequence, a network), with recording and joint tabular Q-learning;
  ``evaluate_kernel``, ``train_kernel`` and ``collect_kernel`` run it over many episodes. Its loop is
  written out (see the note above it). Its plain-Python twin is ``sim.model.fleet_reference``
  (tests/test_fleet_engine.py).
- the one-charger fast path, for a charger over static rUAVs (the paper's missions): ``train_one_kernel``
  and ``evaluate_one_kernel``, which ``sim.learn.qlearning``, ``sim.evaluate.charger``, ``tuav reproduce`` and the
  sweeps run (through ``run_training`` and ``run_evaluation``). It is ``run_episode`` for K = 1 without
  the joint bookkeeping, about three times faster in training. Its twin is ``sim.model.reference``
  (tests/test_engine_twin.py), and it gives ``run_episode``'s numbers bit for bit (the same Q-table,
  the same evaluations: tests/test_fleet_engine.py).

Both loops take their rules from the helpers below: the battery -> level rule (``_level``, kept up to
date incrementally), one rUAV's step (``_ruav_step``) and its leaving (``_ruav_leave``), the uniform
pick (``_pick``), and, compiled from the companion's own functions so that each is written once, the
greedy choice (``companion.core.network_policy.greedy_in_row``), the joint-move rule (``joint_move_ok``,
``move_left``) and the grid's ``action_of``. Static rUAVs read their step's battery change and
harvest from per-(joint-)cell tables (``paper_tables``) where those are small. The state index
``cell * levels^n + sum(l_i * levels^(n-1-i))`` is kept up to date step by step
(``companion.core.grid.state_index`` defines it; the twins use that).

Named tuples, not structrefs, carry the kernels' arguments (``EngineArgs``, ``Policy``, ``Learning``,
``Recording``): numba passes a tuple as a plain struct and reads a field by name as a constant index
into it, where a structref is a boxed, reference-counted object behind a pointer. ``run_episode`` takes
their members into locals once per episode.

Numba's on-disk cache keys a kernel on this file alone: after editing one of the companion's rules
compiled here, touch this file (or delete its ``__pycache__``) so that the kernels are recompiled.

Randomness:
- the policy's own draws (``random``, exploration) come from a ``numpy.random.Generator`` passed in
  (numba draws the same stream as numpy), ``rng.random()`` only, because numba's ``rng.integers`` is
  about ten times slower: a uniform choice among ``k`` items is ``min(int(u * k), k - 1)``;
- the rUAVs' random walks come from the *episode's* stream: a counter-based generator (splitmix64 of
  the episode key, the step and the rUAV), so a walk is a function of the episode alone and common
  random numbers pair policies however many draws each policy makes.

A step, in order (docs/model.md, "Fleets"): the chargers' joint move is chosen from what they observe and
applied (it must be available: every charger on the grid, no two on one cell, no two swapping cells;
a charger that dropped out hovers); then the rUAVs move (paths, random walks), in index order,
without the chargers' knowledge; then every live rUAV's battery changes by the summed power of the
live chargers at everyone's new cells. Joint indices: the chargers' joint cell
``sum_k c_k * cells^(K-1-k)`` and joint action ``sum_k a_k * 9^(K-1-k)``; for K = 1 both are the
cell and the action.
"""

from __future__ import annotations

import types
from collections import namedtuple

import numpy as np
from numba import njit

from companion.core import grid, network_policy
from companion.core.errors import UserError
from sim.model.reference import MOB_PATH, MOB_STATIC, MOB_WALK, ModelArrays

HOVER = grid.HOVER
N_ACTIONS = grid.N_ACTIONS


def _compiled(rule, **rules):
    """A companion rule compiled as it is written, inlined where it is called; ``rules`` binds the other
    rules it calls to their compiled versions (numba compiles only calls to compiled functions)."""
    if rules:
        rule = types.FunctionType(rule.__code__, {**rule.__globals__, **rules}, rule.__name__, rule.__defaults__,
                                  rule.__closure__)
    return njit(cache=True, inline="always")(rule)


# The grid's constants and the companion's rules, as numba sees them: module globals are folded into
# the compiled code as constants, and the rules are plain loops and arithmetic, compiled as they are.
_action_of = _compiled(grid.action_of)
_moves_clash = _compiled(network_policy.moves_clash)
_joint_move_ok = _compiled(network_policy.joint_move_ok, moves_clash=_moves_clash)
_move_left = _compiled(network_policy.move_left, moves_clash=_moves_clash)
_max_q = _compiled(network_policy.max_in_row)
_greedy = _compiled(network_policy.greedy_in_row, max_in_row=_max_q)

# Policy kinds (no-charge needs no kernel: closed form, see sim.evaluate.charger and sim.evaluate.fleet).
KIND_TABLE = 0  # greedy over a (joint) Q-table
KIND_RANDOM = 1
KIND_STATIC = 2  # hover all episode over the start cells given (static or best-static cells)
KIND_LOWEST_FIRST = 3
KIND_MOST_FIRST = 4  # for one charger: the oracle of docs/model.md
KIND_TOUR = 5
KIND_ACTIONS = 6  # replay a given joint-action sequence
KIND_NETWORK = 7  # a network policy (companion.core.network_policy's rule, compiled)
FAST_KINDS = (KIND_TABLE, KIND_RANDOM, KIND_STATIC, KIND_MOST_FIRST)  # what the one-charger fast path runs

# ---------------------------------------------------------------- the kernels' arguments, by name

# A mission as the kernels take it: ModelArrays' arrays and numbers, plus the tables of paper_tables.
EngineArgs = namedtuple("EngineArgs", [
    "pair_w", "next_cell", "avail", "n_avail", "ruav_cells", "mob_kind", "path", "path_len", "every", "walk_p",
    "dropout_step", "tour", "tour_len", "level_pow", "cell_pow", "action_pow",
    "delta_tab", "harv_tab",  # paper_tables: a live rUAV's change and harvest per (joint) cell
    "harvest_w",  # Pr [cells, n]
    "capacity_wh", "consumption_w", "reserve_wh", "step_s", "mu", "nu", "init_lo_wh", "init_hi_wh",
    "wh_per_w",  # T / 3600
    "rows", "cols", "levels", "tour_dwell", "tables"])  # tables: TABLES_* (tables_kind)

# The policy an episode runs: its kind, a masked (joint) Q-table (KIND_TABLE), a joint-action sequence
# (KIND_ACTIONS), a network (KIND_NETWORK: ``net_flat``'s flat parameters and layer sizes).
Policy = namedtuple("Policy", ["kind", "q", "actions", "net_params", "net_sizes"])

# Tabular Q-learning (``on``, KIND_TABLE only) and the exploration rate ``eps`` (also a network's).
Learning = namedtuple("Learning", ["on", "eps", "alpha_table", "gamma", "visits"])

# Per step t (``on``): charger cells after the moves, rUAV cells, batteries at the step's end, harvest,
# reward, joint action; ``obs`` with more than one row: the observation's first ``obs.shape[1]``
# entries at each step's start (and after the last step).
Recording = namedtuple("Recording", ["on", "ccell", "rcell", "battery", "harvest", "reward", "action", "obs"])


def kernel_args(m: ModelArrays) -> EngineArgs:
    """The mission's arrays and numbers as the kernels take them (``W``)."""
    if m.step_power_w is not None:  # the kernels take the power of the new cell only
        raise UserError("transit: the hop between cells is modelled by `tuav simulate` (the reference step), not by "
                        "the compiled engine of evaluate and train; use the mission without its transit section")
    delta_tab, harv_tab = paper_tables(m)
    return EngineArgs(
        m.pair_w, m.next_cell, m.avail, m.n_avail, m.ruav_cells, m.mob_kind, m.path, m.path_len, m.every, m.walk_p,
        m.dropout_step, m.tour, m.tour_len, m.level_pow, m.cell_pow, m.action_pow,
        delta_tab, harv_tab, np.ascontiguousarray(m.harvest_w, dtype=np.float64),
        float(m.capacity_wh), float(m.consumption_w), float(m.reserve_wh), float(m.step_s), float(m.mu), float(m.nu),
        float(m.init_lo_wh), float(m.init_hi_wh), float(m.step_s / 3600.0),
        int(m.rows), int(m.cols), int(m.levels), int(m.tour_dwell), int(tables_kind(m)))


def policy_args(kind: int, q: np.ndarray | None = None, actions=None, net=None) -> Policy:
    """``Policy`` with unused parts filled (the same array types always, so one compilation serves all)."""
    params, sizes = NO_NET if net is None else net
    return Policy(int(kind), np.ascontiguousarray(np.zeros((1, 1)) if q is None else q, dtype=np.float64),
                  np.ascontiguousarray(np.zeros(1) if actions is None else actions, dtype=np.int64),
                  np.ascontiguousarray(params, dtype=np.float64), np.ascontiguousarray(sizes, dtype=np.int64))


def recording(t_max: int, k: int, n: int, n_obs: int = 0) -> Recording:
    """Empty recording arrays for ``t_max`` steps (with ``n_obs``: that many observation entries)."""
    return Recording(True, np.empty((t_max, k), dtype=np.int64), np.empty((t_max, n), dtype=np.int64),
                     np.empty((t_max, n)), np.empty(t_max), np.empty(t_max), np.empty(t_max, dtype=np.int64),
                     np.empty((t_max + 1, n_obs) if n_obs else (1, 1)))


def no_learning(eps: float = 0.0) -> Learning:
    return Learning(False, float(eps), np.empty(1), 0.0, np.empty((1, 1), dtype=np.int64))


# Static rUAVs: per (joint) charger cell tables of the step's battery change and harvest, so the hot
# loop reads two numbers per rUAV instead of summing the chargers' powers (fleet-2x6 random: measured
# in the commit message). Several chargers: only while none has dropped out, and only up to this many
# entries (cells^K x n; fleet-2x6 has 1 536, city-10x10 would have 20 M and sums instead).
TABLES_NONE, TABLES_PAPER, TABLES_JOINT = 0, 1, 2
JOINT_TABLE_MAX = 1 << 16


def tables_kind(m: ModelArrays) -> int:
    """Which tables ``paper_tables`` gives: TABLES_PAPER (one charger, static rUAVs, never dropping out),
    TABLES_JOINT (static rUAVs, several chargers, a small joint grid) or TABLES_NONE."""
    if m.paper_shaped:
        return TABLES_PAPER
    if not m.mobile and m.n_cells**m.n_chargers * m.n_ruavs <= JOINT_TABLE_MAX:
        return TABLES_JOINT
    return TABLES_NONE


def paper_tables(m: ModelArrays) -> tuple[np.ndarray, np.ndarray]:
    """What a live rUAV's battery changes by in one step (before the cap) and what it harvests, per
    (joint) charger cell, [cells^K, n], as numpy computes them (``tables_kind``; else unused).

    One charger (TABLES_PAPER): (Pr - Pc) * T / 3600 and Pr * T / 3600, the twin's expressions, so the
    floats agree with ``sim.model.reference`` bit for bit. Several (TABLES_JOINT): ``run_episode``'s own
    expressions on the summed power (the chargers' powers added in index order, from 0.0), so the
    numbers are those it computes without the tables, bit for bit."""
    kind = tables_kind(m)
    if kind == TABLES_NONE:
        return np.zeros((1, 1)), np.zeros((1, 1))
    hw = np.ascontiguousarray(m.harvest_w, dtype=np.float64)
    if kind == TABLES_PAPER:
        return (hw - m.consumption_w) * m.step_s / 3600.0, hw * m.step_s / 3600.0
    # joint cell jc = sum_k c_k * cells^(K-1-k): C order of the K-dimensional index
    cell_of = np.indices((m.n_cells,) * m.n_chargers).reshape(m.n_chargers, -1)
    pr = np.zeros((cell_of.shape[1], m.n_ruavs))
    for j in range(m.n_chargers):
        pr = pr + hw[cell_of[j]]
    wh_per_w = m.step_s / 3600.0  # the kernel's W.wh_per_w
    return np.ascontiguousarray((pr - m.consumption_w) * wh_per_w), np.ascontiguousarray(pr * wh_per_w)


# ---------------------------------------------------------------- the rules, shared by both loops
#
# Scalars in, scalars out (arrays only indexed): numba increfs and decrefs every array handed to
# an inlined helper, and with a dozen such helpers that cost ten times the step itself (measured:
# 3 M against 30 M steps/s). The Generator is never handed to a helper: the draws
# (``rng.random()``) stay in the loops, since a helper taking it made training five times slower
# (measured: 6.5 M against 31 M steps/s).


@njit(cache=True, inline="always")
def _pick(u, k):
    """The index ``min(int(u * k), k - 1)`` of a uniform choice among ``k`` items from ``u`` ~ U[0, 1)."""
    j = int(u * k)
    return j if j < k else k - 1


@njit(cache=True, inline="always")
def _level(battery_wh, level_wh, levels):
    """docs/model.md battery level of a live rUAV: min(levels - 1, floor(B / (capacity / levels)))."""
    lv = int(np.floor(battery_wh / level_wh))
    lv = min(lv, levels - 1)
    lv = max(lv, 0)
    return lv


@njit(cache=True, inline="always")
def _level_floor(lv, level_wh):
    """A battery below this may have dropped below level ``lv`` (``_level`` then checks exactly)."""
    return lv * level_wh * (1.0 + 1e-9)


@njit(cache=True, inline="always")
def _init_levels(battery, level_wh, levels, level_pow, lvl, thr):
    """Levels of a fresh episode (all live); returns their part of the state index.

    ``thr[i]``: a battery below it may have dropped a level. The loader guarantees Pr < Pc, so
    batteries only fall and levels only drop: this incremental bookkeeping (``_ruav_step``) replaces
    a division and a floor per rUAV per step.
    """
    lsum = 0
    for i in range(battery.shape[0]):
        lv = _level(battery[i], level_wh, levels)
        lvl[i] = lv
        thr[i] = _level_floor(lv, level_wh)
        lsum += lv * level_pow[i]
    return lsum


@njit(cache=True, inline="always")
def _ruav_step(battery_wh, lv, thr, delta_wh, capacity_wh, reserve_wh, level_wh, levels):
    """One live rUAV over one step (``sim.model.reference.step``): its battery changes by ``delta_wh``, capped at
    capacity; below the reserve it leaves (``_ruav_leave`` says when and what it harvested) and counts
    as level 0.

    Returns (battery, level, level floor, leaves). The floor is a function of the level
    (``_level_floor``), so a caller stores level and floor only when the level changed: most steps
    change neither. The received power is not an argument: only a leaving rUAV needs it, and loading
    it every step (from the fast path's per-cell table) cost greedy evaluation 15 % (measured).
    """
    after = min(battery_wh + delta_wh, capacity_wh)
    if after < reserve_wh:
        return reserve_wh, 0, thr, True
    if after < thr:
        lv = _level(after, level_wh, levels)
        thr = _level_floor(lv, level_wh)
    return after, lv, thr, False


@njit(cache=True, inline="always")
def _ruav_leave(battery_wh, pr, t_s, consumption_w, reserve_wh):
    """An rUAV leaving in the step that starts at ``t_s`` with ``battery_wh``, at received power ``pr``: it
    crosses the reserve at the interpolated time and harvests only until then (``sim.model.reference.step``).

    Returns (harvested_wh, leaving time in s).
    """
    dt = (battery_wh - reserve_wh) / (consumption_w - pr) * 3600.0
    return pr * dt / 3600.0, t_s + dt


@njit(cache=True, inline="always")
def _cell_stride(levels, n):
    """levels^n: the (joint) charger cell's weight in the state index."""
    stride = 1
    for _ in range(n):
        stride *= levels
    return stride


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


# ---------------------------------------------------------------- the joint-move rule and the tours


@njit(cache=True)
def joint_available(cur, dropped, next_cell, ja, acts, new):
    """Is joint action ``ja`` available from charger cells ``cur``? Fills ``acts`` and ``new``.

    A charger that dropped out can only hover (its autopilot holds it; docs/fleets.md (D)); the rest is
    the joint-move rule (``companion.core.network_policy.joint_move_ok``).
    """
    _split(ja, acts)
    for j in range(cur.shape[0]):
        if dropped[j] and acts[j] != HOVER:
            return False
        new[j] = next_cell[cur[j], acts[j]]
    return _joint_move_ok(cur, new)


@njit(cache=True, inline="always")
def _split(ja, acts):
    """The chargers' actions of joint action ``ja`` into ``acts`` [K]."""
    for j in range(acts.shape[0] - 1, -1, -1):
        acts[j] = ja % N_ACTIONS
        ja //= N_ACTIONS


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


# ---------------------------------------------------------------- one episode, any mission, any policy
#
# The step is written out in one loop, its rules in the scalar helpers above. Scalars in, scalars out
# (arrays only indexed): numba increfs and decrefs every array handed to an inlined helper, and in this
# loop its pruning of those pairs fails, so that each array-taking helper costs more than the step
# itself (measured: run_episode split into helpers by concern, on named tuples or on plain arrays, ran
# fleet-2x6's static, random and most-battery-first policies 2.5 to 10 times slower). Only the slow
# paths take arrays: a network's pass and the observation (tens of microseconds a step), the recording. The arguments
# come as named tuples, taken into locals once per episode. The Generator is never handed to a helper
# either: a helper taking it made training five times slower (measured: 6.5 M against 31 M steps/s).


@njit(cache=True, inline="always")
def _observe(obs, t, cur, dropped, battery, live, rcell, mob_kind, path, every, path_len, rows, cols, capacity_wh):
    """The fleet-v2 observation into ``obs`` (``companion.core.network_policy.observation``: docs/model.md
    "Fleets", then the cells of the coming step: a live path rUAV's next, the rest stay or walk unseen)."""
    k = cur.shape[0]
    n = battery.shape[0]
    rs = max(1, rows - 1)
    cs = max(1, cols - 1)
    for j in range(k):
        obs[3 * j] = (cur[j] // cols) / rs
        obs[3 * j + 1] = (cur[j] % cols) / cs
        obs[3 * j + 2] = 0.0 if dropped[j] else 1.0
    for i in range(n):
        obs[3 * k + 4 * i] = battery[i] / capacity_wh if live[i] else 0.0
        obs[3 * k + 4 * i + 1] = 1.0 if live[i] else 0.0
        obs[3 * k + 4 * i + 2] = (rcell[i] // cols) / rs
        obs[3 * k + 4 * i + 3] = (rcell[i] % cols) / cs
        nc = rcell[i]
        if live[i] and mob_kind[i] == MOB_PATH:
            nc = path[i, (t // every[i]) % path_len[i]]
        obs[3 * k + 4 * n + 2 * i] = (nc // cols) / rs
        obs[3 * k + 4 * n + 2 * i + 1] = (nc % cols) / cs


@njit(cache=True, inline="always")
def _network_input(h, obs, prior, n_in, prior_bonus):
    """A network's input into ``h``: the observation's first entries, then with a prior its moves
    ``prior`` one-hot (9 per charger)."""
    k = prior.shape[0]
    n_in_obs = n_in
    if prior_bonus > 0.0:
        n_in_obs = n_in - N_ACTIONS * k
        for j in range(k):
            for a in range(N_ACTIONS):
                h[n_in_obs + N_ACTIONS * j + a] = 1.0 if a == prior[j] else 0.0
    for x in range(n_in_obs):
        h[x] = obs[x]


@njit(cache=True, inline="always")
def _forward(net_params, net_sizes, h_in, h_out):
    """The MLP on ``h_in`` (ReLU between layers), its output left in ``h_in``. Layer by layer: the bias,
    then each nonzero input's row of W added in input order."""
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


@njit(cache=True, inline="always")
def _network_choice(h, prior, prior_bonus, cur, dropped, next_cell, vals, acts, new):
    """A network's joint move from its output ``h`` (``NetworkPolicy.choose``): charger j's head
    ``h[9j:9j + 9]``, the prior's move given the bonus, and per charger in index order the greedy choice
    among the moves ``move_left`` allows it; a charger that dropped out hovers."""
    for j in range(cur.shape[0]):
        a = HOVER
        if not dropped[j]:
            for b in range(N_ACTIONS):
                v = h[N_ACTIONS * j + b]
                if prior_bonus > 0.0 and b == prior[j]:
                    v += prior_bonus
                vals[j, b] = v if _move_left(cur, new, j, next_cell[cur[j], b]) else -np.inf
            a = _greedy(vals, j, N_ACTIONS, HOVER)
        acts[j] = a
        new[j] = next_cell[cur[j], a]


# ---- the step


@njit(cache=True, inline="always")
def _record(rec_ccell, rec_rcell, rec_battery, rec_harvest, rec_reward, rec_action, t, cur, rcell, battery,
            harvested, reward, ja):
    """Step ``t`` recorded: charger cells after the moves, rUAV cells, batteries, harvest, reward, joint action."""
    rec_ccell[t, :] = cur
    rec_rcell[t, :] = rcell
    rec_battery[t, :] = battery
    rec_harvest[t] = harvested
    rec_reward[t] = reward
    rec_action[t] = ja


@njit(cache=True, inline="always")
def _record_obs(rec_obs, t, obs):
    for x in range(rec_obs.shape[1]):
        rec_obs[t, x] = obs[x]


@njit(cache=True)
def run_episode(pol, battery0, cells0, key, rng, W, learn, rec, out_ft):
    """One episode from ``battery0`` [n] and charger cells ``cells0`` [K] under ``pol`` (a ``Policy``), with
    ``learn`` (a ``Learning``) and ``rec`` (a ``Recording``); returns (steps, harvested_wh).

    Policies (``kind``): KIND_TABLE (greedy over the masked joint table ``q``, ties: all hover, else
    the lowest joint index), KIND_RANDOM, KIND_STATIC (hover over ``cells0``), KIND_LOWEST_FIRST,
    KIND_MOST_FIRST, KIND_TOUR, KIND_ACTIONS (replay ``actions``; returns -(k + 1) if action k is
    unavailable). ``out_ft`` [n] gets the flying times in seconds. With ``rec`` every step is
    recorded (cells after the step's moves, batteries at its end, harvest, reward, joint action).

    With ``learn`` (KIND_TABLE only): epsilon-greedy with ``eps`` (one uniform for the test when
    0 < eps < 1, one more for an exploratory joint move: ``train_one_kernel``'s draws) and
    the Q-learning update of ``q`` after every step (no bootstrap on the last step), the learning
    rate ``alpha_table[visits]`` as in ``train_one_kernel``.

    KIND_NETWORK: the MLP in ``net_params`` (flat: per layer W [in, out] row-major, then b [out]; one
    more number after them is a prior's bonus, see ``net_flat``) with layer sizes ``net_sizes``, ReLU
    between layers, one head of N_ACTIONS per charger, reading the first ``net_sizes[0]`` entries of
    the fleet-v2 observation; with a bonus, most-battery-first's joint move is computed first, the
    network reads the first ``net_sizes[0] - 9K`` entries of the observation and then those moves
    one-hot, and each charger's prior move gets the bonus added; the joint move chosen as in
    ``companion.core.network_policy.choose_joint``; with ``eps`` > 0 epsilon-greedy (exploration as the
    random policy). With ``rec_obs`` of T + 1 rows the first ``rec_obs.shape[1]`` entries of the
    observation at each step's start (and after the last step) are recorded.
    """
    # Every array into a local first: the loop then reads no tuple (see the note above).
    kind, q, actions, net_params, net_sizes = pol
    learn, eps, alpha_table, gamma, visits = learn
    rec, rec_ccell, rec_rcell, rec_battery, rec_harvest, rec_reward, rec_action, rec_obs = rec
    pair_w, next_cell, avail, n_avail, ruav_cells = W.pair_w, W.next_cell, W.avail, W.n_avail, W.ruav_cells
    mob_kind, path, path_len, every, walk_p = W.mob_kind, W.path, W.path_len, W.every, W.walk_p
    dropout_step, tour, tour_len, level_pow, cell_pow = W.dropout_step, W.tour, W.tour_len, W.level_pow, W.cell_pow
    action_pow, delta_tab, harv_tab, static_w = W.action_pow, W.delta_tab, W.harv_tab, W.harvest_w
    capacity_wh, consumption_w, reserve_wh, step_s = W.capacity_wh, W.consumption_w, W.reserve_wh, W.step_s
    mu, nu, wh_per_w = W.mu, W.nu, W.wh_per_w
    cols, levels, dwell, tables = W.cols, W.levels, W.tour_dwell, W.tables != TABLES_NONE
    n = battery0.shape[0]
    k = cells0.shape[0]
    na = action_pow[0] * N_ACTIONS
    first_drop = dropout_step[0]
    for j in range(k):
        first_drop = min(first_drop, dropout_step[j])
    n_alpha = alpha_table.shape[0]
    level_wh = capacity_wh / levels
    cell_stride = _cell_stride(levels, n)
    hover_ja = 0
    for _ in range(k):
        hover_ja = hover_ja * N_ACTIONS + HOVER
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
    rcell = ruav_cells.copy()
    cur = cells0.copy()
    new = np.empty(k, dtype=np.int64)
    acts = np.empty(k, dtype=np.int64)
    target = np.empty(k, dtype=np.int64)
    dropped = np.zeros(k, dtype=np.bool_)
    pcell = np.empty(k, dtype=np.int64)
    prs = np.empty(n)
    claimed = np.zeros(n, dtype=np.bool_)
    tour_pos = np.zeros(k, dtype=np.int64)
    dwell_count = np.zeros(k, dtype=np.int64)
    rows = W.rows
    n_obs = 3 * k + 6 * n  # fleet-v2 (companion.core.network_policy.observation)
    obs = np.zeros(n_obs)
    widest = 1
    net_len = 0
    for li in range(net_sizes.shape[0]):
        widest = max(widest, net_sizes[li])
        if li > 0:
            net_len += net_sizes[li - 1] * net_sizes[li] + net_sizes[li]
    prior_bonus = 0.0
    if kind == KIND_NETWORK and net_params.shape[0] > net_len:
        prior_bonus = net_params[net_len]
    prior = np.full(k, HOVER, dtype=np.int64)
    h_in = np.zeros(widest)
    h_out = np.zeros(widest)
    vals = np.empty((k, N_ACTIONS))  # the network's move values, -inf where the rule forbids
    record_obs = rec_obs.shape[0] > 1
    if kind == KIND_TOUR:
        tour_start(cur, rcell, tour, tour_len, cols, tour_pos, dwell_count)
    lsum = _init_levels(battery, level_wh, levels, level_pow, lvl, thr)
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
            _observe(obs, t, cur, dropped, battery, live, rcell, mob_kind, path, every, path_len, rows, cols,
                     capacity_wh)
            if record_obs:
                _record_obs(rec_obs, t, obs)
        if kind == KIND_RANDOM or explore:
            # Uniform over the available joint moves: each live charger uniform over its on-grid
            # moves, redrawn until the joint move is available (rejection keeps it uniform). One
            # charger: exactly one draw, the fast path's.
            while True:
                for j in range(k):
                    if dropped[j]:
                        acts[j] = HOVER
                    else:
                        c = cur[j]
                        acts[j] = avail[c, _pick(rng.random(), n_avail[c])]
                    new[j] = next_cell[cur[j], acts[j]]
                ok = True
                for i in range(k):
                    for j in range(i + 1, k):
                        if _moves_clash(cur[i], new[i], cur[j], new[j]):
                            ok = False
                if ok:
                    break
        elif kind == KIND_TABLE:
            if not learn:
                s = cur[0] * cell_pow[0]
                for j in range(1, k):
                    s += cur[j] * cell_pow[j]
                s = s * cell_stride + lsum
            if not any_dropped:  # the masked row holds the whole rule
                best_a = _greedy(q, s, na, hover_ja)
            else:  # the masked row holds the rest of the rule; a dropped charger hovers. greedy_in_row
                # over the row with those moves masked too, written out: masking a copy of the row first
                # made joint-table training on pair-3x3-dropout twice as slow (measured)
                best = -np.inf
                best_a = hover_ja
                for a in range(na):
                    v = q[s, a]
                    if v > best:
                        x = a
                        okd = True
                        for j in range(k - 1, -1, -1):
                            if dropped[j] and x % N_ACTIONS != HOVER:
                                okd = False
                            x //= N_ACTIONS
                        if okd:
                            best = v
                            best_a = a
                if q[s, hover_ja] == best:
                    best_a = hover_ja
            x = best_a
            for j in range(k - 1, -1, -1):
                acts[j] = x % N_ACTIONS
                x //= N_ACTIONS
            for j in range(k):
                new[j] = next_cell[cur[j], acts[j]]
        elif kind == KIND_NETWORK and prior_bonus == 0.0:
            pass  # chosen below, after the prior (if any)
        elif kind == KIND_STATIC:
            for j in range(k):
                acts[j] = HOVER
                new[j] = cur[j]
        elif kind == KIND_ACTIONS:
            if t >= actions.shape[0]:
                return t, total
            x = actions[t]
            if x < 0 or x >= na:
                return -(t + 1), total
            for j in range(k - 1, -1, -1):
                acts[j] = x % N_ACTIONS
                x //= N_ACTIONS
            ok = True
            for j in range(k):
                if dropped[j] and acts[j] != HOVER:
                    ok = False
                new[j] = next_cell[cur[j], acts[j]]
            if not (ok and _joint_move_ok(cur, new)):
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
                most = kind == KIND_MOST_FIRST or kind == KIND_NETWORK  # a network's prior: most-battery-first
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
                best_a = HOVER
                if target[j] >= 0:
                    best_d = _dist_key(cur[j], target[j], cols)
                    for a in range(N_ACTIONS):
                        nc = next_cell[cur[j], a]
                        if nc < 0:
                            continue
                        ok = True  # move_left, written out: scalars only in this loop
                        for o in range(k):
                            if o < j and _moves_clash(cur[o], new[o], cur[j], nc):
                                ok = False
                            if o > j and _moves_clash(cur[o], cur[o], cur[j], nc):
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
        if kind == KIND_NETWORK and not explore:
            for j in range(k):
                prior[j] = acts[j]  # most-battery-first's joint move when there is a prior (D)
            _network_input(h_in, obs, prior, net_sizes[0], prior_bonus)
            _forward(net_params, net_sizes, h_in, h_out)
            _network_choice(h_in, prior, prior_bonus, cur, dropped, next_cell, vals, acts, new)
        ja = acts[0]
        for j in range(1, k):
            ja = ja * N_ACTIONS + acts[j]
        for j in range(k):
            cur[j] = new[j]
        # ---- the rUAVs move (docs/model.md "Fleets"): index order, without the chargers' knowledge; gone ones
        # neither move nor block; a walk move off the grid or onto a live rUAV's cell is skipped.
        if any_mobile:
            for i in range(n):
                if not live[i]:
                    continue
                mk = mob_kind[i]
                if mk == MOB_PATH:
                    rcell[i] = path[i, (t // every[i]) % path_len[i]]
                elif mk == MOB_WALK and episode_uniform(key, t, i, 0) < walk_p[i]:
                    jj = _pick(episode_uniform(key, t, i, 1), N_ACTIONS - 1)
                    nc = next_cell[rcell[i], jj if jj < HOVER else jj + 1]  # the 8 neighbours: every move but hover
                    if nc >= 0:
                        for o in range(n):
                            if o != i and live[o] and rcell[o] == nc:
                                nc = -1
                                break
                    if nc >= 0:
                        rcell[i] = nc
        # ---- energy at everyone's cells: the summed power of the live chargers (index order) times
        # T / 3600 (D: one multiplication, not a division per rUAV; the two differ in the last bit only).
        # With `tables` (static rUAVs, nobody dropped out) the per-(joint-)cell tables of paper_tables hold
        # those numbers (one charger: the twin's, bit for bit). Leaving as in sim.model.reference.step.
        harvested = 0.0
        n_left = 0
        n_pc = 0  # the live chargers' cells, in index order: once per step, not a test per rUAV and charger
        for j in range(k):
            if not dropped[j]:
                pcell[n_pc] = cur[j]
                n_pc += 1
        use_tables = tables and not any_dropped
        jc = 0
        if use_tables:
            for j in range(k):
                jc += cur[j] * cell_pow[j]
        elif not any_mobile:
            # static rUAVs: every rUAV's summed power at once, charger by charger along the table's
            # contiguous rows (the same sums in the same order), not a gather per rUAV (city-10x10: 3
            # chargers, 20 rUAVs; measured in the commit message)
            for i in range(n):
                prs[i] = 0.0
            for j in range(n_pc):
                c = pcell[j]
                for i in range(n):
                    prs[i] += static_w[c, i]
        for i in range(n):
            if not live[i]:
                continue
            if use_tables:
                pr = -1.0  # loaded only if it leaves (see _ruav_step)
                delta = delta_tab[jc, i]
                step_harvest = harv_tab[jc, i]
            else:
                pr = 0.0
                if any_mobile:
                    for j in range(n_pc):
                        pr += pair_w[pcell[j], rcell[i]]
                else:  # static rUAVs: summed above
                    pr = prs[i]
                delta = (pr - consumption_w) * wh_per_w
                step_harvest = pr * wh_per_w
            lv0 = lvl[i]  # a local: the compiler then knows an unchanged level is unchanged
            b, lv, th, leaves = _ruav_step(battery[i], lv0, thr[i], delta, capacity_wh, reserve_wh, level_wh,
                                           levels)
            if leaves:
                if use_tables:  # static rUAVs: the power the tables were made of
                    pr = 0.0
                    for j in range(n_pc):
                        pr += static_w[pcell[j], i]
                h, out_ft[i] = _ruav_leave(battery[i], pr, t_s, consumption_w, reserve_wh)
                harvested += h
                live[i] = False
                n_left += 1
            else:
                harvested += step_harvest
            battery[i] = b
            if lv != lv0:  # rare (a level dropped, or it left): see _ruav_step
                lsum += (lv - lv0) * level_pow[i]
                lvl[i], thr[i] = lv, th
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
                if not next_dropped:
                    best = _max_q(q, s2, na)
                else:  # max_in_row over the moves left, written out (see the table's greedy choice above)
                    best = -np.inf
                    for a in range(na):
                        v = q[s2, a]
                        if v > best:
                            x = a
                            okd = True
                            for j in range(k - 1, -1, -1):
                                if t + 1 >= dropout_step[j] and x % N_ACTIONS != HOVER:
                                    okd = False
                                x //= N_ACTIONS
                            if okd:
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
            _record(rec_ccell, rec_rcell, rec_battery, rec_harvest, rec_reward, rec_action, t, cur, rcell, battery,
                    harvested, reward, ja)
        t += 1
    if record_obs and t < rec_obs.shape[0]:  # the observation after the last step
        for j in range(k):
            dropped[j] = t >= dropout_step[j]
        _observe(obs, t, cur, dropped, battery, live, rcell, mob_kind, path, every, path_len, rows, cols, capacity_wh)
        _record_obs(rec_obs, t, obs)
    return t, total


@njit(cache=True, inline="always")
def _no_recording():
    return Recording(False, np.empty((1, 1), dtype=np.int64), np.empty((1, 1), dtype=np.int64), np.empty((1, 1)),
                     np.empty(1), np.empty(1), np.empty(1, dtype=np.int64), np.empty((1, 1)))


@njit(cache=True)
def evaluate_kernel(kind, q, battery0, cells0, keys, rng, W, out_ft_min, out_harvested_wh, out_steps,
                    net_params, net_sizes):
    """``run_episode`` over rows of ``battery0`` [E, n], ``cells0`` [E, K], ``keys`` [E]."""
    n = battery0.shape[1]
    ft = np.empty(n)
    pol = Policy(kind, q, np.empty(1, dtype=np.int64), net_params, net_sizes)
    learn = Learning(False, 0.0, np.empty(1), 0.0, np.empty((1, 1), dtype=np.int64))
    rec = _no_recording()
    for e in range(battery0.shape[0]):
        steps, harvested = run_episode(pol, battery0[e], cells0[e], keys[e], rng, W, learn, rec, ft)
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
    ``train_one_kernel``'s draws, and so is the whole run (tests check the Q-table bit for bit).
    Returns the number of steps.
    """
    lo, hi = W.init_lo_wh, W.init_hi_wh
    n = W.ruav_cells.shape[0]
    k = listed_cells.shape[0]
    n_cells = W.pair_w.shape[0]
    any_mobile = False
    for i in range(n):
        if W.mob_kind[i] != MOB_STATIC:
            any_mobile = True
    battery = np.empty(n)
    cells0 = np.empty(k, dtype=np.int64)
    taken = np.zeros(n_cells, dtype=np.bool_)
    ft = np.empty(n)
    pol = Policy(KIND_TABLE, q, np.empty(1, dtype=np.int64), np.zeros(1), np.zeros(1, dtype=np.int64))
    rec = _no_recording()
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
        t, _ = run_episode(pol, battery, cells0, key, rng, W, Learning(True, eps[e], alpha_table, gamma, visits), rec,
                           ft)
        steps += t
        total = 0.0
        for i in range(n):
            total += ft[i]
        out_mean_flying_min[e] = total / n / 60.0
    return steps


def net_flat(weights, prior_bonus: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A network's weights as the kernels take them: flat parameters (with a prior, its bonus appended)
    and layer sizes."""
    sizes = [weights[0].shape[0]] + [w.shape[1] for w in weights[0::2]]
    parts = [np.ascontiguousarray(w, dtype=np.float64).ravel() for w in weights]
    if prior_bonus > 0.0:
        parts.append(np.array([prior_bonus]))
    return np.concatenate(parts), np.array(sizes, dtype=np.int64)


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
    rec = Recording(True, np.empty((t_max, k), dtype=np.int64), np.empty((t_max, n), dtype=np.int64),
                    np.empty((t_max, n)), np.empty(t_max), np.empty(t_max), np.empty(t_max, dtype=np.int64),
                    np.empty((t_max + 1, n_obs)))
    pol = Policy(KIND_NETWORK, np.zeros((1, 1)), np.empty(1, dtype=np.int64), net_params, net_sizes)
    learn = Learning(False, eps, np.empty(1), 0.0, np.empty((1, 1), dtype=np.int64))
    row = 0
    for e in range(battery0.shape[0]):
        steps, _ = run_episode(pol, battery0[e], cells0[e], keys[e], rng, W, learn, rec, ft)
        for t in range(steps + 1):
            out_obs[row + t, :] = rec.obs[t]
        for t in range(steps):
            out_action[row + t] = rec.action[t]
            out_reward[row + t] = rec.reward[t]
            out_done[row + t] = t == steps - 1
        out_action[row + steps] = -1  # the row after an episode's last step starts no transition
        out_reward[row + steps] = 0.0
        out_done[row + steps] = True
        out_steps[e] = steps
        for i in range(n):
            out_ft_min[e, i] = ft[i] / 60.0
        row += steps + 1
    return row


# ---------------------------------------------------------------- the one-charger fast path
#
# One charger over static rUAVs: ``run_episode`` with K = 1 and nothing moving, written without the
# joint bookkeeping (joint indices, the joint-move rule, mobility, drop-outs, recording), on the
# per-cell tables of ``paper_tables``. Same rules (the helpers above), same draws in the same order,
# same numbers (tests/test_fleet_engine.py); three times ``run_episode``'s training speed.


@njit(cache=True, inline="always")
def _one_step(cell, battery, live, ft, lvl, thr, t_s, harvest_w, delta_tab, harv_tab, level_pow, capacity_wh,
              consumption_w, reserve_wh, level_wh, levels):
    """Every live rUAV over one step with the charger at ``cell``; returns (harvested_wh, n_left, change of
    the levels' part of the state index)."""
    harvested = 0.0
    n_left = 0
    dsum = 0
    for i in range(battery.shape[0]):
        if live[i]:
            lv0 = lvl[i]  # a local: the compiler then knows an unchanged level is unchanged
            b, lv, th, leaves = _ruav_step(battery[i], lv0, thr[i], delta_tab[cell, i], capacity_wh, reserve_wh,
                                           level_wh, levels)
            if leaves:
                h, ft[i] = _ruav_leave(battery[i], harvest_w[cell, i], t_s, consumption_w, reserve_wh)
                harvested += h
                live[i] = False
                n_left += 1
            else:
                harvested += harv_tab[cell, i]
            battery[i] = b
            if lv != lv0:  # rare (a level dropped, or it left): see _ruav_step
                dsum += (lv - lv0) * level_pow[i]
                lvl[i], thr[i] = lv, th
    return harvested, n_left, dsum


@njit(cache=True)
def train_one_kernel(q, visits, eps, alpha_table, gamma, rng, W, out_mean_flying_min):
    """Tabular Q-learning over ``len(eps)`` episodes; updates ``q`` and ``visits`` in place.

    ``q`` is masked: unavailable actions hold -inf (see ``mask_q``). ``eps[k]``: exploration rate
    of episode k. ``alpha_table[v]``: learning rate of the (v+1)-th update of a (state, action)
    pair, the last entry holding beyond the end; a one-entry table is a constant rate and then
    ``visits`` is left alone. Draws, in order: per episode n battery uniforms then one start-cell
    uniform; per step one uniform for the eps test when 0 < eps < 1, and one more for an
    exploratory action (``train_kernel``'s draws for one charger). Returns the number of steps.
    """
    next_cell, avail, n_avail, level_pow = W.next_cell, W.avail, W.n_avail, W.level_pow
    delta_tab, harv_tab, harvest_w = W.delta_tab, W.harv_tab, W.harvest_w
    capacity_wh, consumption_w, reserve_wh, step_s = W.capacity_wh, W.consumption_w, W.reserve_wh, W.step_s
    mu, nu, lo, hi = W.mu, W.nu, W.init_lo_wh, W.init_hi_wh
    levels = W.levels
    n = level_pow.shape[0]
    n_cells = next_cell.shape[0]
    level_wh = capacity_wh / levels
    cell_stride = _cell_stride(levels, n)
    n_alpha = alpha_table.shape[0]
    battery = np.empty(n)
    live = np.empty(n, dtype=np.bool_)
    ft = np.empty(n)
    lvl = np.empty(n, dtype=np.int64)
    thr = np.empty(n)
    alpha0 = alpha_table[0]  # held in a register: the stores into q could alias the table
    steps = 0
    for k in range(eps.shape[0]):
        e = eps[k]
        for i in range(n):
            battery[i] = lo + (hi - lo) * rng.random()
            live[i] = True
        cell = _pick(rng.random(), n_cells)
        n_live = n
        t_s = 0.0
        lsum = _init_levels(battery, level_wh, levels, level_pow, lvl, thr)
        s = cell * cell_stride + lsum
        while n_live > 0:
            if e >= 1.0 or (e > 0.0 and rng.random() < e):
                a = avail[cell, _pick(rng.random(), n_avail[cell])]
            else:
                a = _greedy(q, s, N_ACTIONS, HOVER)
            cell = next_cell[cell, a]
            harvested, n_left, dsum = _one_step(cell, battery, live, ft, lvl, thr, t_s, harvest_w, delta_tab, harv_tab,
                                                 level_pow, capacity_wh, consumption_w, reserve_wh, level_wh, levels)
            t_s += step_s
            n_live -= n_left
            lsum += dsum
            reward = mu * harvested + nu * n_left
            s2 = cell * cell_stride + lsum
            # The step that ends the episode does not bootstrap.
            target = reward + gamma * _max_q(q, s2, N_ACTIONS) if n_live > 0 else reward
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


@njit(cache=True)
def evaluate_one_kernel(kind, q, battery0, start_cell, rng, W, out_flying_min, out_harvested_wh, out_steps):
    """One episode per row of ``battery0`` [E, n] from ``start_cell`` [E] under one policy of FAST_KINDS:
    KIND_TABLE (masked ``q``), KIND_RANDOM (one ``rng.random()`` per step), KIND_STATIC (hover) or
    KIND_MOST_FIRST (the oracle: one step towards the live rUAV with the most battery, lowest index on
    ties, ``grid.action_of`` of the signs; for one charger, with nothing in the way, that is the move
    ``run_episode``'s rule picks, the closest to the target)."""
    next_cell, avail, n_avail, ruav_cells, level_pow = W.next_cell, W.avail, W.n_avail, W.ruav_cells, W.level_pow
    delta_tab, harv_tab, harvest_w = W.delta_tab, W.harv_tab, W.harvest_w
    capacity_wh, consumption_w, reserve_wh, step_s = W.capacity_wh, W.consumption_w, W.reserve_wh, W.step_s
    cols, levels = W.cols, W.levels
    n = battery0.shape[1]
    level_wh = capacity_wh / levels
    cell_stride = _cell_stride(levels, n)
    battery = np.empty(n)
    live = np.empty(n, dtype=np.bool_)
    ft = np.empty(n)
    lvl = np.empty(n, dtype=np.int64)
    thr = np.empty(n)
    # The table is fixed here, so a state's greedy action is worked out once, at its first visit (-1:
    # not yet): one load a step instead of scanning the row (measured in the commit message).
    greedy_of = np.full(q.shape[0] if kind == KIND_TABLE else 1, -1, dtype=np.int8)
    for ep in range(battery0.shape[0]):
        for i in range(n):
            battery[i] = battery0[ep, i]
            live[i] = True
        cell = start_cell[ep]
        n_live = n
        t_s = 0.0
        total_harvest = 0.0
        steps = 0
        lsum = _init_levels(battery, level_wh, levels, level_pow, lvl, thr)
        while n_live > 0:
            if kind == KIND_TABLE:
                s = cell * cell_stride + lsum
                a = greedy_of[s]
                if a < 0:
                    a = _greedy(q, s, N_ACTIONS, HOVER)
                    greedy_of[s] = a
            elif kind == KIND_RANDOM:
                a = avail[cell, _pick(rng.random(), n_avail[cell])]
            elif kind == KIND_STATIC:
                a = HOVER
            else:
                target = -1
                best = -np.inf
                for i in range(n):
                    if live[i] and battery[i] > best:
                        best = battery[i]
                        target = i
                tc = ruav_cells[target]
                a = _action_of(np.sign(tc // cols - cell // cols), np.sign(tc % cols - cell % cols))
            cell = next_cell[cell, a]
            harvested, n_left, dsum = _one_step(cell, battery, live, ft, lvl, thr, t_s, harvest_w, delta_tab, harv_tab,
                                                 level_pow, capacity_wh, consumption_w, reserve_wh, level_wh, levels)
            lsum += dsum
            total_harvest += harvested
            t_s += step_s
            n_live -= n_left
            steps += 1
        for i in range(n):
            out_flying_min[ep, i] = ft[i] / 60.0
        out_harvested_wh[ep] = total_harvest
        out_steps[ep] = steps


# ---------------------------------------------------------------- Python entry points


def mask_q(m: ModelArrays, q: np.ndarray) -> np.ndarray:
    """A copy of a one-charger ``q`` with -inf at the unavailable actions: the kernels' working form."""
    return np.where(m.next_cell[np.arange(q.shape[0]) // m.cell_stride] >= 0, q, -np.inf)


def unmask_q(q_masked: np.ndarray) -> np.ndarray:
    """Back to a finite table (0 at the unavailable actions, which no policy takes) for the policy file."""
    return np.where(np.isfinite(q_masked), q_masked, 0.0)


def run_training(m: ModelArrays, q: np.ndarray, visits: np.ndarray, eps: np.ndarray, alpha_table: np.ndarray,
                 gamma: float, rng: np.random.Generator, out_mean_flying_min: np.ndarray) -> int:
    """Tabular Q-learning of a one-charger static mission (the fast path); returns the steps taken."""
    if not m.paper_shaped:
        raise ValueError("run_training takes one charger over static rUAVs; fleets train with train_kernel")
    return int(train_one_kernel(q, visits, np.ascontiguousarray(eps, dtype=np.float64),
                                np.ascontiguousarray(alpha_table, dtype=np.float64), float(gamma), rng,
                                kernel_args(m), out_mean_flying_min))


def run_evaluation(m: ModelArrays, kind: int, q: np.ndarray | None, battery_wh: np.ndarray, start_cell: np.ndarray,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One-charger static mission, a policy of FAST_KINDS (KIND_STATIC hovers over ``m.static_cells``
    whatever the start cell); returns (flying_time_min [E, n], harvested_wh [E])."""
    if not m.paper_shaped or kind not in FAST_KINDS:
        raise ValueError("run_evaluation takes one charger over static rUAVs; fleets evaluate with evaluate_kernel")
    b0 = np.ascontiguousarray(battery_wh, dtype=np.float64)
    sc = np.ascontiguousarray(start_cell, dtype=np.int64)
    if kind == KIND_STATIC:
        sc = np.full(b0.shape[0], m.static_cells[0], dtype=np.int64)
    q = np.zeros((1, N_ACTIONS)) if q is None else mask_q(m, np.asarray(q, dtype=np.float64))
    ft = np.empty(b0.shape)
    hv = np.empty(b0.shape[0])
    steps = np.empty(b0.shape[0], dtype=np.int64)
    evaluate_one_kernel(int(kind), np.ascontiguousarray(q, dtype=np.float64), b0, sc, rng, kernel_args(m),
                        ft, hv, steps)
    return ft, hv
