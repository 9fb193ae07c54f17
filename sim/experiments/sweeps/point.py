"""Compute one sweep point from its config: the same train and evaluate calls a single run makes.

``run_point`` is what every executor runs (a local process pool, a Ray cluster, or a plain loop
in a test), so a point's numbers do not depend on where it ran: training is sim.learn.qlearning.train with
the point's seed, evaluation is sim.evaluate.charger.evaluate on sim.evaluate.charger.sample_conditions of the
point's evaluation seed (common random numbers within a setting). A network learner (sim.learn.registry)
trains with its DQNConfig and is evaluated by sim.evaluate.fleet on sim.evaluate.fleet.sample_fleet_conditions
of the same seed: for one charger the same episodes and the same numbers, so it pairs with the
reference policies.
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np

from companion.core.mission import mission_from_dict
from sim.experiments.sweeps.spec import LEARNED, code_fingerprint, point_key

CURVE_POINTS = 500  # training curves are kept as means of episodes // 500 consecutive episodes
WINDOW_FRACTION = 50  # training start/end means over 1/50 of the episodes (1,000 of the paper's 50,000)


def run_point(config: dict[str, Any]) -> dict[str, Any]:
    """Train (learned policies) and evaluate one point; returns its record (metrics and arrays)."""
    from sim.evaluate.charger import evaluate, sample_conditions
    from sim.learn.qlearning import Protocol, train

    t0, c0 = time.perf_counter(), time.process_time()
    mission = mission_from_dict(config["mission"], f"point {point_key(config)}")
    ev = config["evaluation"]
    metrics: dict[str, Any] = {}
    arrays: dict[str, np.ndarray] = {}
    if config["policy"] == LEARNED and config["learner"]["name"] in _network_learners():
        return _run_network_point(config, mission, t0, c0)
    if config["policy"] == LEARNED:
        # The learner's parameters as recorded (not looked up by name): a stored config reruns as it ran.
        res = train(mission, Protocol(**config["learner"]), seed=config["seed"])
        policy = res.q
        curve = res.episode_flying_time_min
        n = curve.size
        window = max(1, n // WINDOW_FRACTION)
        bin_size = max(1, n // CURVE_POINTS)
        nb = n // bin_size
        arrays["curve_binned_min"] = curve[: nb * bin_size].reshape(nb, bin_size).mean(axis=1)
        metrics.update({
            "training_start_min": float(curve[:window].mean()),
            "training_end_min": float(curve[-window:].mean()),
            "window_episodes": window, "curve_bin_episodes": bin_size,
            "episodes": int(res.protocol.episodes), "eps_zero_episode": int(res.protocol.eps_zero_episode),
            "training_steps": int(res.steps), "training_kernel_s": float(res.seconds),
        })
    else:
        policy = config["policy"]
    cond = sample_conditions(mission, ev["episodes"], ev["seed"])
    result = evaluate(mission, policy, cond, seed=ev["seed"])
    episode_mean = result.episode_mean_min
    arrays["episode_mean_min"] = episode_mean
    se = float(episode_mean.std(ddof=1) / np.sqrt(episode_mean.size)) if episode_mean.size > 1 else float("nan")
    metrics.update({"mean_min": float(episode_mean.mean()), "se_min": se,
                    "harvested_wh_mean": float(result.harvested_wh.mean())})
    return _record(config, metrics, arrays, t0, c0)


def _network_learners() -> tuple[str, ...]:
    from sim.learn.registry import NAMES

    return NAMES


def _run_network_point(config: dict[str, Any], mission, t0: float, c0: float) -> dict[str, Any]:
    """A network learner's point: train with the recorded DQNConfig, evaluate the kept network."""
    from sim.evaluate.fleet import evaluate_fleet, sample_fleet_conditions
    from sim.learn.deep_q import DQNConfig
    from sim.learn.registry import TRAINERS

    params = dict(config["learner"])
    name = params.pop("name")
    cfg = DQNConfig(**{**params, "hidden": tuple(params["hidden"])})
    res = TRAINERS[name](mission, seed=config["seed"], config=cfg)
    ev = config["evaluation"]
    result = evaluate_fleet(mission, res.network, sample_fleet_conditions(mission, ev["episodes"], ev["seed"]))
    episode_mean = result.metric("mean_min")
    se = float(episode_mean.std(ddof=1) / np.sqrt(episode_mean.size)) if episode_mean.size > 1 else float("nan")
    metrics = {"mean_min": float(episode_mean.mean()), "se_min": se,
               "harvested_wh_mean": float(result.harvested_wh.mean()), "episodes": int(params["episodes"]),
               "training_steps": int(res.env_steps), "training_updates": int(res.updates),
               "training_greedy_min": res.metadata["final_greedy_mean_flying_time_min"]}
    arrays = {"episode_mean_min": episode_mean, "curve_greedy_min": np.asarray(res.curve_greedy_min)}
    return _record(config, metrics, arrays, t0, c0)


def _record(config, metrics, arrays, t0: float, c0: float) -> dict[str, Any]:
    timing = {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0, "pid": os.getpid(),
              "host": os.uname().nodename}
    return {"key": point_key(config), "code": code_fingerprint(), "config": config, "metrics": metrics,
            "timing": timing, "arrays": arrays}


def run_batch(configs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One task of an executor: several cheap points in a row (sim.experiments.sweeps.batching says how many)."""
    return [run_point(c) for c in configs]
