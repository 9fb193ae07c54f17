"""Fleet evaluation on common random numbers, with every metric of docs/model.md.

Every policy runs from the same initial batteries, charger start cells and episode keys (the rUAVs'
random walks), so differences are paired. Metrics per episode: mean flying time over the rUAVs
(the paper's), the minimum flying time, Jain's fairness index of the flying times
(``(sum x)^2 / (n sum x^2)``) and the total harvested energy; each is compared with the standard
error of the paired per-episode differences. A one-charger static mission gives exactly the numbers
of ``sim.evaluate.charger`` (tests/test_fleet_engine.py).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from companion.core.errors import UserError
from sim.engine import kernels as engine
from sim.evaluate.baselines import FLEET_POLICY_NAMES
from sim.evaluate.charger import SIGNIFICANCE_SE
from sim.evaluate.occupancy import no_charge_bound, recorded_episodes
from sim.learn.qlearning import STREAM_CONDITIONS, STREAM_RANDOM_POLICY, stream
from sim.model.reference import ModelArrays, model_arrays

POLICY_KINDS = {"random": engine.KIND_RANDOM, "static": engine.KIND_STATIC, "best-static": engine.KIND_STATIC,
                "lowest-battery-first": engine.KIND_LOWEST_FIRST, "most-battery-first": engine.KIND_MOST_FIRST,
                "tour": engine.KIND_TOUR}
METRICS = ("mean_min", "min_min", "jain", "harvested_wh")


@dataclass
class FleetConditions:
    battery_wh: np.ndarray  # float64 [E, n]
    start_cells: np.ndarray  # int64 [E, K]
    keys: np.ndarray  # uint64 [E]: each episode's own stream (rUAV random walks)

    @property
    def n_episodes(self) -> int:
        return int(self.battery_wh.shape[0])


def sample_start_cells(rng: np.random.Generator, n_cells: int, k: int, size: int) -> np.ndarray:
    """int64 [size, K]: distinct uniform cells per episode; for K = 1 exactly ``sim.evaluate.charger``'s draw."""
    if k == 1:
        return rng.integers(n_cells, size=size).astype(np.int64)[:, None]
    return np.argsort(rng.random((size, n_cells)), axis=1)[:, :k].astype(np.int64)


def sample_fleet_conditions(mission, n_episodes: int, seed: int) -> FleetConditions:
    """Batteries i.i.d. U(init range), then the start cells, then the episode keys, from one stream.

    The first two are ``sim.evaluate.charger.sample_conditions``'s draws for one charger; listed
    ``chargers.start_cells`` replace the drawn cells.
    """
    if n_episodes < 1:
        raise UserError(f"--episodes: expected a positive number of episodes, got {n_episodes}")
    rng = stream(seed, STREAM_CONDITIONS)
    lo, hi = mission.battery.init_range_wh
    battery = rng.uniform(lo, hi, size=(n_episodes, mission.n_ruavs))
    cells = sample_start_cells(rng, mission.grid.n_cells, mission.n_chargers, n_episodes)
    listed = mission.chargers.start_cells
    if listed is not None:
        cells[:] = [r * mission.grid.cols + c for r, c in listed]
    keys = rng.integers(0, np.iinfo(np.int64).max, size=n_episodes, dtype=np.int64).astype(np.uint64)
    return FleetConditions(battery, np.ascontiguousarray(cells), keys)


@dataclass
class FleetResult:
    flying_time_min: np.ndarray  # float64 [E, n]
    harvested_wh: np.ndarray  # float64 [E]
    steps: np.ndarray  # int64 [E]
    occupied: np.ndarray | None = None  # int64 [E]: charger-steps over a live rUAV (sim.evaluate.occupancy)
    bound: np.ndarray | None = None  # int64 [E]: the occupancy bound's charger-steps

    @property
    def occupancy_share(self) -> float | None:
        """Occupied charger-steps over the bound's, summed over the episodes (None: not recorded)."""
        if self.occupied is None:
            return None
        total = int(self.bound.sum())
        return float(self.occupied.sum()) / total if total > 0 else 0.0

    def metric(self, name: str) -> np.ndarray:
        """[E] per-episode values of one of METRICS."""
        ft = self.flying_time_min
        if name == "mean_min":
            return ft.mean(axis=1)
        if name == "min_min":
            return ft.min(axis=1)
        if name == "jain":
            return ft.sum(axis=1) ** 2 / (ft.shape[1] * (ft**2).sum(axis=1))
        if name == "harvested_wh":
            return self.harvested_wh
        raise ValueError(name)


def table_of(policy):
    """A joint Q-table [table states, 9^K] from an array or a policy object with ``.q``, else None."""
    if isinstance(policy, np.ndarray):
        return policy
    q = getattr(policy, "q", None)
    return q if isinstance(q, np.ndarray) else None


def mask_table(fa: ModelArrays, q: np.ndarray) -> np.ndarray:
    """-inf at the joint moves unavailable from each joint cell (shared cells, swaps, off-grid)."""
    k, cells = fa.n_chargers, fa.n_cells
    na = fa.n_joint_actions
    ok = np.zeros((cells**k, na), dtype=bool)
    acts = np.empty(k, dtype=np.int64)
    new = np.empty(k, dtype=np.int64)
    dropped = np.zeros(k, dtype=np.bool_)
    for jc in range(cells**k):
        cur = np.array([(jc // cells ** (k - 1 - j)) % cells for j in range(k)], dtype=np.int64)
        if len(set(cur.tolist())) < k:
            continue  # not a reachable joint cell: no move is taken from it
        for a in range(na):
            ok[jc, a] = engine.joint_available(cur, dropped, fa.next_cell, a, acts, new)
    rows = np.arange(q.shape[0]) // fa.cell_stride
    return np.where(ok[rows], q, -np.inf)


def evaluate_fleet(mission, policy, cond: FleetConditions, seed: int = 0, fa: ModelArrays | None = None,
                   masked_table: np.ndarray | None = None, occupancy: bool = False) -> FleetResult:
    """``policy``: a name in FLEET_POLICY_NAMES, a joint Q-table (or object with ``.q``), or a network
    policy (``companion.core.network_policy.NetworkPolicy``). ``seed`` only matters for ``random``.
    With ``occupancy`` every step is recorded and the result holds the occupancy bound's counts
    (``sim.evaluate.occupancy``); the other figures are the same, bit for bit."""
    fa = fa or model_arrays(mission)
    b0 = np.ascontiguousarray(cond.battery_wh, dtype=np.float64)
    e = b0.shape[0]
    if b0.shape[1] != fa.n_ruavs or cond.start_cells.shape != (e, fa.n_chargers):
        raise ValueError(f"conditions do not fit {fa.n_ruavs} rUAVs / {fa.n_chargers} chargers")
    if isinstance(policy, str) and policy == "no-charge":
        ft = (b0 - fa.reserve_wh) / fa.consumption_w * 60.0
        if not occupancy:
            return FleetResult(ft, np.zeros(e), np.zeros(e, dtype=np.int64))
        return FleetResult(ft, np.zeros(e), np.zeros(e, dtype=np.int64), np.zeros(e, dtype=np.int64),
                           no_charge_bound(fa, b0, fa.n_chargers))
    net = engine.NO_NET
    q = table_of(policy)
    cells0 = np.ascontiguousarray(cond.start_cells, dtype=np.int64)
    if q is not None:
        want = (fa.n_table_states, fa.n_joint_actions)
        if q.shape != want:
            raise UserError(f"Q-table shape {q.shape} does not fit mission {mission.name} {want}")
        kind = engine.KIND_TABLE
        qm = masked_table if masked_table is not None else mask_table(fa, np.asarray(q, dtype=np.float64))
    elif hasattr(policy, "weights"):  # a companion.core.network_policy.NetworkPolicy
        kind = engine.KIND_NETWORK
        qm = np.zeros((1, 1))
        net = engine.net_flat(policy.weights, policy.prior_bonus)
    elif isinstance(policy, str) and policy in POLICY_KINDS:
        kind = POLICY_KINDS[policy]
        qm = np.zeros((1, 1))
        if policy in ("static", "best-static"):
            cells = fa.static_cells if policy == "static" else fa.best_static_cells
            cells0 = np.ascontiguousarray(np.broadcast_to(cells, (e, fa.n_chargers)))
    else:
        raise UserError(f"unknown policy {policy!r} "
                        f"(expected a policy file or one of: {', '.join(FLEET_POLICY_NAMES)})")
    keys = np.ascontiguousarray(cond.keys, dtype=np.uint64)
    rng = stream(seed, STREAM_RANDOM_POLICY)
    if occupancy:
        return FleetResult(*recorded_episodes(fa, kind, np.ascontiguousarray(qm), b0, cells0, keys, rng, net))
    ft = np.empty((e, fa.n_ruavs))
    hv = np.empty(e)
    steps = np.empty(e, dtype=np.int64)
    engine.evaluate_kernel(kind, np.ascontiguousarray(qm), b0, cells0, keys, rng, engine.kernel_args(fa), ft, hv,
                           steps, *net)
    return FleetResult(ft, hv, steps)


def _mean_se(x: np.ndarray) -> tuple[float, float]:
    se = float(x.std(ddof=1) / np.sqrt(x.size)) if x.size > 1 else float("nan")
    return float(x.mean()), se


def compare_fleet(mission, policies: dict[str, object], cond: FleetConditions, seed: int = 0,
                  results: dict[str, FleetResult] | None = None, occupancy: bool = True) -> dict:
    """Every metric's mean and SE per policy (with ``occupancy``, its ``occupancy_share`` too) and every
    pair's paired difference per metric (plain data).

    A pair's ``verdict`` (on the mean flying time, the paper's figure) names the better policy only
    beyond 3 paired standard errors.
    """
    fa = model_arrays(mission)
    results = dict(results or {})
    for name, pol in policies.items():
        if name not in results:
            results[name] = evaluate_fleet(mission, pol, cond, seed, fa=fa, occupancy=occupancy)
    out = {}
    for name in policies:
        r = results[name]
        out[name] = {}
        for m in METRICS:
            mean, se = _mean_se(r.metric(m))
            out[name][m] = {"mean": mean, "se": se}
        out[name]["per_ruav_mean_min"] = [float(x) for x in r.flying_time_min.mean(axis=0)]
        if r.occupied is not None:
            out[name]["occupancy_share"] = r.occupancy_share
    pairs = []
    for a, b in itertools.combinations(policies, 2):
        entry = {"a": a, "b": b}
        for m in METRICS:
            d = results[a].metric(m) - results[b].metric(m)
            mean, se = _mean_se(d)
            entry[m] = {"diff": mean, "se": se, "z": mean / se if se > 0 else None}
        d = entry["mean_min"]
        significant = abs(d["z"]) > SIGNIFICANCE_SE if d["z"] is not None else d["diff"] != 0
        entry["verdict"] = (f"{a} better" if d["diff"] > 0 else f"{b} better") if significant \
            else "no significant difference"
        pairs.append(entry)
    return {"mission": mission.name, "n_episodes": cond.n_episodes, "seed": int(seed), "policies": out,
            "paired": pairs, "significance_se": SIGNIFICANCE_SE}
