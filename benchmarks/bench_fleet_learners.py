"""Fleet learner training time and memory (the goal: per mission on 2 cores, city-10x10 under 15 min).

Per network mission, the residual learner (``sim.learn.residual``, its default episodes) trains the 5
seeds ``tuav fleet-reproduce`` trains, on a pool of 2 worker processes (one BLAS thread each: with
the default threads the two workers' OpenBLAS threads spin against each other). Recorded: the
mission's wall time, each seed's training time and each worker's peak RSS."""

from __future__ import annotations

import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ("fleet-2x6", "city-10x10", "mobile-5x5")
SEEDS = 5
WORKERS = 2
GOAL_S = {"city-10x10": 15 * 60}


def _train(name: str, seed: int) -> tuple[float, float, int]:
    import resource

    from companion.core.mission import load_mission
    from sim.learn import residual
    mission = load_mission(ROOT / "mission_configs" / f"{name}.yaml")
    t0 = time.perf_counter()
    r = residual.train_residual(mission, seed=seed)
    seconds = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux
    return seconds, peak_mb, int(r.env_steps)


def run() -> dict:
    os.environ["OPENBLAS_NUM_THREADS"] = "1"  # read when numpy loads in each (spawned, not forked) worker
    out: dict = {"what": f"residual learner, {SEEDS} seeds per mission on {WORKERS} worker processes, default "
                         "episodes; wall s per mission, train s per seed, peak RSS per worker",
                 "load_average_1min_before": round(os.getloadavg()[0], 2), "cpu_count": os.cpu_count()}
    for name in MISSIONS:
        t0 = time.perf_counter()
        with ProcessPoolExecutor(WORKERS, mp_context=multiprocessing.get_context("spawn")) as pool:
            runs = list(pool.map(_train, [name] * SEEDS, range(SEEDS)))
        entry = {"wall_s": round(time.perf_counter() - t0, 1),
                 "train_s_per_seed": [round(s, 1) for s, _, _ in runs],
                 "peak_rss_mb_max": round(max(m for _, m, _ in runs), 1),
                 "env_steps_per_seed": [n for _, _, n in runs]}
        if name in GOAL_S:
            entry["goal_wall_s"] = GOAL_S[name]
            entry["goal_met"] = entry["wall_s"] <= GOAL_S[name]
        out[name] = entry
    out["load_average_1min_after"] = round(os.getloadavg()[0], 2)
    return out
