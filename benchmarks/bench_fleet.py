"""Fleet engine speed (sim/engine/kernels.py): env steps/s on one core of the compiled fleet engine, random policy
(the joint-move rule included: rejection of unavailable joint moves) and most-battery-first, per fleet
mission; joint-table training speed; compile excluded (numba's on-disk cache). Goals:
10 M steps/s for fleet-2x6 and 1 M for city-10x10, random policy."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
GOALS = {"fleet-2x6": 10e6, "city-10x10": 1e6}
EPISODES = {"scenario-1": 20_000, "fleet-2x6": 20_000, "city-10x10": 5_000, "mobile-5x5": 20_000,
            "pair-3x3-dropout": 20_000}


def _rate(mission, policy, cond) -> float:
    from sim.evaluate.fleet import evaluate_fleet

    best = 0.0
    for _ in range(3):  # the best of three: the machine is shared, the slowest runs measure the others
        t0 = time.perf_counter()
        r = evaluate_fleet(mission, policy, cond)
        best = max(best, float(r.steps.sum()) / (time.perf_counter() - t0))
    return best


def run() -> dict:
    from companion.core.mission import load_mission
    from sim.evaluate.fleet import evaluate_fleet, sample_fleet_conditions
    from sim.learn import joint_tabular as tabular

    out: dict = {"what": "env steps/s, one core, compile excluded, best of 3; random policy includes the "
                         "joint-move rule", "load_average_1min_before": round(os.getloadavg()[0], 2)}
    for name, episodes in EPISODES.items():
        mission = load_mission(ROOT / "mission_configs" / f"{name}.yaml")
        evaluate_fleet(mission, "random", sample_fleet_conditions(mission, 5, 1))  # compile / load the cache
        cond = sample_fleet_conditions(mission, episodes, 0)
        entry = {"random_steps_per_s": round(_rate(mission, "random", cond)),
                 "most_battery_first_steps_per_s": round(_rate(mission, "most-battery-first", cond))}
        if name in GOALS:
            entry["goal_random_steps_per_s"] = GOALS[name]
            entry["goal_met"] = entry["random_steps_per_s"] >= GOALS[name]
        out[name] = entry
    pair = load_mission(ROOT / "mission_configs" / "pair-3x3-dropout.yaml")
    tabular.train_table(pair, "decay", episodes=10)  # compile
    r = tabular.train_table(pair, "decay", seed=0)
    out["pair-3x3-dropout"]["joint_table_train_s"] = round(r.seconds, 2)
    out["pair-3x3-dropout"]["joint_table_steps_per_s"] = round(r.steps / r.seconds)
    out["pair-3x3-dropout"]["joint_table_mb"] = round(r.q.nbytes / 1e6, 1)
    out["load_average_1min_after"] = round(os.getloadavg()[0], 2)
    out["cpu_count"] = os.cpu_count()
    out["numpy"] = np.__version__
    return out
