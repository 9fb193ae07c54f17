"""The occupancy bound, the physical limit of a policy (docs/fleets.md, "Against the physical limit").

An rUAV one cell away from a charger receives about 1 % of the power of one directly under it, and
every Wh harvested adds ``Wh / consumption`` to a flying time, so no policy harvests more than "every
live charger directly over a distinct live rUAV in every step". Per episode, with "live" at the
step's start and the cells those of the step (after the chargers' and the rUAVs' moves):

- occupied: the charger-steps of live chargers directly over a live rUAV (chargers never share a
  cell, so each such charger is over an rUAV of its own);
- bound: ``sum over steps of min(live chargers, live rUAVs)``.

A policy's occupancy share is its occupied charger-steps over the bound, summed over the episodes.
The episodes are the engine's (``sim.engine.kernels.run_episode``, recording each step), so the flying
times and harvests come out as ``sim.evaluate.fleet.evaluate_fleet``'s, bit for bit.
"""

from __future__ import annotations

import numpy as np

from sim.engine import kernels as engine
from sim.model.reference import ModelArrays


def recorded_episodes(fa: ModelArrays, kind: int, q, battery0, cells0, keys, rng, net):
    """Every episode of ``kind`` recorded step by step: (flying times min [E, n], harvested Wh [E],
    steps [E], occupied charger-steps [E], bound [E])."""
    e, n = battery0.shape
    k = cells0.shape[1]
    t_max = fa.max_steps()
    W = engine.kernel_args(fa)
    pol = engine.policy_args(kind, q, net=net)
    rec = engine.recording(t_max, k, n, n_obs=3 * k + 4 * n)  # fleet-v1 at each step's start: the live flags
    learn = engine.no_learning()
    ft = np.empty(n)
    out_ft = np.empty((e, n))
    out_hv = np.empty(e)
    out_steps = np.empty(e, dtype=np.int64)
    occupied = np.zeros(e, dtype=np.int64)
    bound = np.zeros(e, dtype=np.int64)
    for i in range(e):
        steps, harvested = engine.run_episode(pol, battery0[i], cells0[i], keys[i], rng, W, learn, rec, ft)
        out_ft[i] = ft / 60.0
        out_hv[i] = harvested
        out_steps[i] = steps
        occupied[i], bound[i] = occupancy(rec.obs[:steps], rec.ccell[:steps], rec.rcell[:steps], k, n)
    return out_ft, out_hv, out_steps, occupied, bound


def occupancy(obs: np.ndarray, charger_cells: np.ndarray, ruav_cells: np.ndarray, k: int, n: int) -> tuple[int, int]:
    """(occupied charger-steps, bound) of one episode from the observations at each step's start [T, >= 3K + 4n]
    and the cells during each step [T, K] and [T, n]."""
    charger_live = obs[:, 2:3 * k:3] > 0.5
    ruav_live = obs[:, 3 * k + 1:3 * k + 4 * n:4] > 0.5
    over = (charger_cells[:, :, None] == ruav_cells[:, None, :]) & ruav_live[:, None, :]  # [T, K, n]
    occupied = int((over.any(axis=2) & charger_live).sum())
    bound = int(np.minimum(charger_live.sum(axis=1), ruav_live.sum(axis=1)).sum())
    return occupied, bound


def no_charge_bound(fa: ModelArrays, battery0: np.ndarray, k: int) -> np.ndarray:
    """The bound [E] of episodes in which nothing charges: an rUAV is live at the start of step t while
    t * T is within its flying time (the engine's leaving step); a charger while t is before its drop-out."""
    ft_s = (battery0 - fa.reserve_wh) / fa.consumption_w * 3600.0
    steps = int(np.ceil(ft_s.max() / fa.step_s)) + 1
    t_s = np.arange(steps) * fa.step_s
    ruavs = (ft_s[:, None, :] >= t_s[None, :, None]).sum(axis=2)  # [E, T]
    drop = np.asarray(fa.dropout_step[:k])
    chargers = (np.arange(steps)[:, None] < drop[None, :]).sum(axis=1)  # [T]
    return np.minimum(ruavs, chargers[None, :]).sum(axis=1)
