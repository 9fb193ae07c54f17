"""Batch evaluation of policies on common random numbers (docs/model.md, "Metrics").

Every policy runs from the same initial batteries and start cells (``Conditions``), so that
differences between policies are paired: their standard error is that of the per-episode
differences, much smaller than either policy's own spread.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from companion.core.errors import UserError
from sim.engine import kernels as engine
from sim.learn.qlearning import STREAM_CONDITIONS, STREAM_RANDOM_POLICY, stream
from sim.model import reference as model

POLICY_NAMES = model.POLICY_NAMES
# The oracle of docs/model.md is the fleet's most-battery-first for one charger (the same moves).
_KINDS = {"random": engine.KIND_RANDOM, "static": engine.KIND_STATIC, "oracle": engine.KIND_MOST_FIRST}
SIGNIFICANCE_SE = 3.0  # "better" only beyond 3 paired standard errors


@dataclass
class Conditions:
    battery_wh: np.ndarray  # float64 [E, n]
    start_cell: np.ndarray  # int64 [E]

    @property
    def n_episodes(self) -> int:
        return int(self.battery_wh.shape[0])


def sample_conditions(mission, n_episodes: int, seed: int) -> Conditions:
    """Initial batteries i.i.d. U(init range) and uniform start cells, from their own stream."""
    if n_episodes < 1:
        raise UserError(f"--episodes: expected a positive number of episodes, got {n_episodes}")
    rng = stream(seed, STREAM_CONDITIONS)
    lo, hi = mission.battery.init_range_wh
    battery = rng.uniform(lo, hi, size=(n_episodes, mission.n_ruavs))
    start = rng.integers(mission.grid.n_cells, size=n_episodes).astype(np.int64)
    return Conditions(battery_wh=battery, start_cell=start)


@dataclass
class EvalResult:
    flying_time_min: np.ndarray  # float64 [E, n]
    harvested_wh: np.ndarray  # float64 [E]

    @property
    def episode_mean_min(self) -> np.ndarray:
        """[E]: each episode's mean flying time over its rUAVs."""
        return self.flying_time_min.mean(axis=1)


def _q_of(policy):
    if isinstance(policy, np.ndarray):
        return policy
    q = getattr(policy, "q", None)  # a companion.core.policy_file.Policy or a TrainResult
    return q if isinstance(q, np.ndarray) else None


def evaluate(mission, policy, conditions: Conditions, seed: int = 0) -> EvalResult:
    """``policy``: a Q array [states, 9] (or an object with ``.q``), or a name in POLICY_NAMES.

    ``seed`` only matters for ``random``, which draws from its own stream.
    """
    n = mission.n_ruavs
    b0 = np.asarray(conditions.battery_wh, dtype=np.float64)
    if b0.ndim != 2 or b0.shape[1] != n or conditions.start_cell.shape != (b0.shape[0],):
        raise ValueError(f"conditions do not fit {n} rUAVs: {b0.shape}, {conditions.start_cell.shape}")
    if isinstance(policy, str) and policy == "no-charge":
        ft = (b0 - mission.battery.reserve_wh) / mission.battery.consumption_w * 60.0
        return EvalResult(flying_time_min=ft, harvested_wh=np.zeros(b0.shape[0]))
    m = model.model_arrays(mission)
    q = _q_of(policy)
    if q is not None:
        if q.shape != (mission.n_states, 9):
            raise UserError(f"Q-table shape {q.shape} does not fit mission {mission.name} ({mission.n_states}, 9)")
        kind = engine.KIND_TABLE
    elif isinstance(policy, str) and policy in _KINDS:
        kind = _KINDS[policy]
    else:
        raise UserError(f"unknown policy {policy!r} (expected a Q-table or one of: {', '.join(POLICY_NAMES)})")
    ft, hv = engine.run_evaluation(m, kind, q, b0, conditions.start_cell, stream(seed, STREAM_RANDOM_POLICY))
    return EvalResult(flying_time_min=ft, harvested_wh=hv)


def _mean_se(x: np.ndarray) -> tuple[float, float]:
    se = float(x.std(ddof=1) / np.sqrt(x.size)) if x.size > 1 else float("nan")
    return float(x.mean()), se


def compare(mission, policies: dict[str, object], conditions: Conditions, seed: int = 0,
            results: dict[str, EvalResult] | None = None) -> dict:
    """Means and standard errors of the episode mean flying time, and every paired difference.

    Returns plain data (JSON-serialisable). A pair's ``verdict`` names the better policy only
    when the difference exceeds 3 paired standard errors. ``results`` may hold evaluations
    already made (on the same conditions) to avoid running them twice.
    """
    results = dict(results or {})
    for name, pol in policies.items():
        if name not in results:
            results[name] = evaluate(mission, pol, conditions, seed)
    out_pol = {}
    for name in policies:
        r = results[name]
        mean, se = _mean_se(r.episode_mean_min)
        out_pol[name] = {"mean_min": mean, "se_min": se,
                         "per_ruav_mean_min": [float(x) for x in r.flying_time_min.mean(axis=0)],
                         "harvested_wh_mean": float(r.harvested_wh.mean())}
    pairs = []
    for a, b in itertools.combinations(policies, 2):
        d = results[a].episode_mean_min - results[b].episode_mean_min
        mean, se = _mean_se(d)
        if se > 0:
            z = mean / se
            significant = abs(z) > SIGNIFICANCE_SE
        else:  # no spread at all: any difference is exact
            z = None
            significant = mean != 0
        verdict = (f"{a} better" if mean > 0 else f"{b} better") if significant else "no significant difference"
        pairs.append({"a": a, "b": b, "mean_diff_min": mean, "se_min": se, "z": None if z is None else float(z),
                      "verdict": verdict})
    return {"n_episodes": conditions.n_episodes, "seed": int(seed), "policies": out_pol, "paired": pairs,
            "significance_se": SIGNIFICANCE_SE}
