"""Reproduction of the paper's results: Fig. 3, 4, 5 and a results table, from nothing.

Plan: the shipped sweep spec sim/experiments/sweeps/reproduce.yaml: seven *settings* (scenario 1-3 at the
paper's 35 W; scenario 1 also at 15, 25, 45, 55 W). In each setting every training protocol is
trained from K seeds, and every learned Q-table and every reference policy is evaluated on the
same ``eval_episodes`` initial conditions (common random numbers, sim.evaluate.charger.sample_conditions
with the run's seed). The points (one per setting, protocol and seed, plus one per setting and
baseline) run through sim.experiments.sweeps like any sweep (local processes or a Ray cluster, resumable);
their results are gathered by key, so the numbers do not depend on scheduling or worker count.

Errors of the learned policy (``two_way_se``): a learned figure varies with the training seed
and with the evaluation episodes. With Y[j, e] (seed j of K, episode e of E; for a paired
difference Y = learned - baseline on the same episode) the standard error of the grand mean is
    SE = sqrt( var_j(mean_e Y[j, :]) / K  +  var_e(mean_j Y[:, e]) / E )
the between-seed term plus the episode term. The seeds share the episodes, so the episode term
is that of the seed-averaged episode values. With K = 1 only the episode term exists (flagged).
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

PAPER_PT_W = 35.0
POWER_SCENARIO = "scenario-1"
COMPARED_WITH = ("random", "static", "no-charge")  # every policy's paired difference against these
SIGNIFICANCE_SE = 3.0

# What the paper reports (Section V), beside ours in the table.
PAPER_CLAIMS = {
    "training_start_min": 71.5,
    "training_end_min": 77.0,
    "beats_random_and_static": "significantly outperforms both (Fig. 4)",
    "gain_vs_random_pct_55w": 14.0,
    "gain_vs_static_pct_55w": 19.0,
}


@dataclass(frozen=True)
class Setting:
    key: str  # e.g. "scenario-1@35W"
    scenario: str
    pt_w: float
    figures: tuple[str, ...]  # which figures use it: "fig3", "fig4", "fig5"


def figures_of(scenario: str, pt_w: float) -> tuple[str, ...]:
    """Fig. 3 and 4 show every scenario at the paper's power, Fig. 5 scenario 1 at every power."""
    return (("fig3", "fig4") if pt_w == PAPER_PT_W else ()) + (("fig5",) if scenario == POWER_SCENARIO else ())


def learned_name(protocol: str) -> str:
    return f"q-{protocol}"


# ---------------------------------------------------------------- points (sim.experiments.sweeps)


def sweep_points(config: dict) -> list:
    """The run's sweep points, from its config: one per (setting, protocol, seed), one per (setting, baseline).

    The protocols' parameters come from the config (not looked up by name), so that a rerun from an
    old config.json trains exactly as that run did.
    """
    from sim.experiments.sweeps.spec import LEARNED, make_point

    ev = {"episodes": config["eval_episodes"], "seed": config["seed"]}
    points = []
    for st in config["settings"]:
        labels = {"setting": st["key"], "mission": st["scenario"], "radio.pt_w": st["pt_w"]}
        for p in config["protocols"]:
            for s in config["training_seeds"]:
                points.append(make_point(st["mission"], LEARNED, st["protocols"][p], s, ev, {**labels, "learner": p}))
        for b in config["baselines"]:
            points.append(make_point(st["mission"], b, None, None, ev, labels))
    return points


def _job_results(config: dict, points: list, records: dict[str, dict]) -> list[dict]:
    """Sweep records -> the per-(setting, protocol, seed) and per-setting results ``aggregate`` reads."""
    results: list[dict] = []
    baselines: dict[str, dict] = {}
    for pt in points:
        rec = records[pt.key]
        m, t, key = rec["metrics"], rec["timing"], pt.labels["setting"]
        if pt.labels.get("learner") is not None:
            results.append({
                "kind": "train", "key": key, "protocol": pt.labels["learner"], "seed": pt.config["seed"],
                "episode_mean_min": rec["arrays"]["episode_mean_min"],
                "curve_binned_min": rec["arrays"]["curve_binned_min"], "curve_bin_episodes": m["curve_bin_episodes"],
                "start_mean_min": m["training_start_min"], "end_mean_min": m["training_end_min"],
                "window_episodes": m["window_episodes"], "eps_zero_episode": m["eps_zero_episode"],
                "episodes": m["episodes"], "steps": m["training_steps"],
                "seconds": t["wall_s"], "cpu_seconds": t["cpu_s"]})
        else:
            b = baselines.setdefault(key, {"kind": "baseline", "key": key, "episode_mean_min": {}, "seconds": 0.0,
                                           "cpu_seconds": 0.0})
            b["episode_mean_min"][pt.config["policy"]] = rec["arrays"]["episode_mean_min"]
            b["seconds"] += t["wall_s"]
            b["cpu_seconds"] += t["cpu_s"]
    return results + list(baselines.values())


# ---------------------------------------------------------------- statistics


def _mean_se_1d(x: np.ndarray) -> tuple[float, float]:
    return float(x.mean()), float(x.std(ddof=1) / np.sqrt(x.size)) if x.size > 1 else float("nan")


def two_way_se(y: np.ndarray) -> tuple[float, float]:
    """Mean and SE of a [K seeds, E episodes] array: between-seed plus episode term (module doc)."""
    k, e = y.shape
    episode_term = y.mean(axis=0).var(ddof=1) / e if e > 1 else 0.0
    seed_term = y.mean(axis=1).var(ddof=1) / k if k > 1 else 0.0
    return float(y.mean()), float(np.sqrt(seed_term + episode_term))


def paired(y: np.ndarray, base: np.ndarray) -> dict[str, Any]:
    """Learned-or-baseline ``y`` ([K, E] or [E]) minus a baseline [E], on the same episodes."""
    d = np.atleast_2d(y) - base[None, :]
    mean, se = two_way_se(d)
    per_seed = d.mean(axis=1)
    per_seed_se = d.std(axis=1, ddof=1) / np.sqrt(d.shape[1])
    z = mean / se if se > 0 else (float("inf") if mean > 0 else float("-inf") if mean < 0 else 0.0)
    return {
        "diff_min": mean, "se_min": se, "z": float(z),
        "better_3se": bool(z > SIGNIFICANCE_SE), "worse_3se": bool(z < -SIGNIFICANCE_SE),
        "gain_pct": float(100.0 * mean / base.mean()),
        "seeds_better_3se": int(np.sum(per_seed > SIGNIFICANCE_SE * per_seed_se)),
        "n_seeds": int(d.shape[0]),
        "per_seed_diff_min": [float(x) for x in per_seed],
    }


def summarise_setting(setting: Setting, baselines: dict[str, np.ndarray], learned: dict[str, np.ndarray],
                      training: dict[str, dict]) -> dict[str, Any]:
    """All numbers of one setting: means, SEs, paired differences, share of the oracle's gain."""
    nc, oracle = baselines["no-charge"], baselines["oracle"]
    oracle_gain = float((oracle - nc).mean())
    pols: dict[str, Any] = {}
    for name, y in baselines.items():
        mean, se = _mean_se_1d(y)
        pols[name] = {"kind": "baseline", "mean_min": mean, "se_min": se}
    for name, y in learned.items():
        mean, se = two_way_se(y)
        pols[name] = {"kind": "learned", "mean_min": mean, "se_min": se,
                      "per_seed_mean_min": [float(x) for x in y.mean(axis=1)],
                      "se_between_seeds_included": y.shape[0] > 1}
    for name, entry in pols.items():
        y = learned.get(name, baselines.get(name))
        entry["vs"] = {b: paired(y, baselines[b]) for b in COMPARED_WITH if b != name}
        gains = (np.atleast_2d(y) - nc[None, :]).mean(axis=1)
        entry["oracle_gain_pct"] = float(100.0 * gains.mean() / oracle_gain) if oracle_gain > 0 else float("nan")
        entry["oracle_gain_pct_per_seed"] = [float(100.0 * g / oracle_gain) for g in gains]
    return {"key": setting.key, "scenario": setting.scenario, "pt_w": setting.pt_w,
            "figures": list(setting.figures), "policies": pols, "training": training,
            "oracle_gain_over_no_charge_min": oracle_gain}


# ---------------------------------------------------------------- the run


def package_versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for pkg in ("tuav", "numpy", "numba", "matplotlib", "gymnasium", "pyyaml"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def reproduce_spec(n_seeds: int, seed: int, episodes: int | None, eval_episodes: int,
                   spec_path: str | Path | None = None) -> dict[str, Any]:
    """The shipped sweep spec (sim/experiments/sweeps/reproduce.yaml) with this run's seeds and episode counts."""
    from sim.experiments.sweeps import REPRODUCE_SPEC
    from sim.experiments.sweeps.spec import load_spec

    spec = load_spec(spec_path or REPRODUCE_SPEC)
    spec["seeds"] = [int(seed) + i for i in range(n_seeds)]
    spec["evaluation"] = {"episodes": int(eval_episodes), "seed": int(seed)}
    spec["training"] = {"episodes": episodes} if episodes else {}
    return spec


def build_config(n_seeds: int, seed: int, episodes: int | None, eval_episodes: int,
                 spec_path: str | Path | None = None) -> dict[str, Any]:
    """Everything the run depends on: with it, ``run_reproduction`` regenerates every figure.

    The settings, protocols and baselines are those of the shipped sweep spec's points.
    """
    from sim.experiments.sweeps.spec import LEARNED, expand
    from sim.learn.qlearning import DEPLOYMENT_PROTOCOL

    if n_seeds < 1:
        from companion.core.errors import UserError

        raise UserError(f"--seeds: expected at least 1 training seed, got {n_seeds}")
    spec = reproduce_spec(n_seeds, seed, episodes, eval_episodes, spec_path)
    sets: dict[str, dict] = {}
    protocols: list[str] = []
    baselines: list[str] = []
    for pt in expand(spec):
        mission = pt.config["mission"]
        scenario, pt_w = pt.labels["mission"], float(mission["radio"]["pt_w"])
        st = sets.setdefault(pt.setting_key, {
            "key": f"{scenario}@{pt_w:g}W", "scenario": scenario, "pt_w": pt_w,
            "figures": list(figures_of(scenario, pt_w)), "mission": mission, "protocols": {}})
        if pt.config["policy"] == LEARNED:
            st["protocols"][pt.labels["learner"]] = pt.config["learner"]
            protocols += [pt.labels["learner"]] if pt.labels["learner"] not in protocols else []
        else:
            baselines += [pt.config["policy"]] if pt.config["policy"] not in baselines else []
    return {
        "format": "tuav-reproduce-config", "version": 1,
        "seed": int(seed),
        "training_seeds": spec["seeds"],
        "training_episodes": episodes,  # None: each protocol's own (the mission's 50,000)
        "eval_episodes": int(eval_episodes),
        "protocols": protocols, "default_protocol": DEPLOYMENT_PROTOCOL,
        "baselines": baselines,
        "settings": list(sets.values()),
        "significance_se": SIGNIFICANCE_SE,
        "se_method": ("two-way: sqrt(var over seeds of per-seed means / K "
                      "+ var over episodes of seed-averaged values / E)"),
        "paper_claims": PAPER_CLAIMS,
        "versions": package_versions(),
    }


def _log(msg: str, progress: bool) -> None:
    if progress:
        print(f"[reproduce] {msg}", file=sys.stderr, flush=True)


def aggregate(config: dict, results: list[dict]) -> tuple[dict, dict[str, np.ndarray]]:
    """Job results -> summary (JSON) and learning curves (arrays), independent of job order."""
    by_key: dict[str, dict] = {st["key"]: {"baseline": None, "train": {}} for st in config["settings"]}
    for r in results:
        if r["kind"] == "baseline":
            by_key[r["key"]]["baseline"] = r
        else:
            by_key[r["key"]]["train"][(r["protocol"], r["seed"])] = r
    curves: dict[str, np.ndarray] = {}
    out_settings = []
    for st in config["settings"]:
        setting = Setting(st["key"], st["scenario"], st["pt_w"], tuple(st["figures"]))
        got = by_key[st["key"]]
        baselines = got["baseline"]["episode_mean_min"]
        learned, training = {}, {}
        for p in config["protocols"]:
            runs = [got["train"][(p, s)] for s in config["training_seeds"]]
            learned[learned_name(p)] = np.stack([r["episode_mean_min"] for r in runs])
            c = np.stack([r["curve_binned_min"] for r in runs])
            curves[f"{st['key']}|{p}"] = c
            training[p] = {
                "start_mean_min": float(np.mean([r["start_mean_min"] for r in runs])),
                "end_mean_min": float(np.mean([r["end_mean_min"] for r in runs])),
                "window_episodes": runs[0]["window_episodes"],
                "eps_zero_episode": runs[0]["eps_zero_episode"],
                "episodes": runs[0]["episodes"],
                "curve_bin_episodes": runs[0]["curve_bin_episodes"],
                "steps_per_seed": [r["steps"] for r in runs],
            }
        out_settings.append(summarise_setting(setting, baselines, learned, training))
    summary = {"format": "tuav-reproduce-summary", "version": 1, "seed": config["seed"],
               "training_seeds": config["training_seeds"], "eval_episodes": config["eval_episodes"],
               "protocols": config["protocols"], "default_protocol": config["default_protocol"],
               "baselines": config["baselines"], "paper_claims": config["paper_claims"],
               "significance_se": config["significance_se"], "settings": out_settings}
    return summary, curves


def write_outputs(out: Path, config: dict, summary: dict, curves: dict[str, np.ndarray]) -> list[Path]:
    from sim.experiments import figures
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(config, indent=2, sort_keys=True) + "\n")
    (out / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
    with open(out / "learning_curves.npz", "wb") as f:
        np.savez(f, **{k.replace("|", "__"): v for k, v in sorted(curves.items())})
    return [out / "config.json", out / "summary.json", out / "learning_curves.npz",
            *figures.write_all(out, summary, curves)]


def load_outputs(out: Path) -> tuple[dict, dict, dict[str, np.ndarray]]:
    config = json.loads((out / "config.json").read_text())
    summary = json.loads((out / "summary.json").read_text())
    with np.load(out / "learning_curves.npz", allow_pickle=False) as z:
        curves = {k.replace("__", "|"): z[k] for k in z.files}
    return config, summary, curves


def run_reproduction(out: str | Path = "results", n_seeds: int = 5, seed: int = 0, episodes: int | None = None,
                     eval_episodes: int = 10_000, workers: int | None = None, progress: bool = True,
                     config: dict | None = None, ray_address: str | None = None) -> dict[str, Any]:
    """Train, evaluate, aggregate and write every figure and table into ``out``.

    The points run as a sweep (sim.experiments.sweeps) whose store is ``out/sweep``: an interrupted run, run
    again, finishes only the missing points. ``config`` (a config.json of an earlier run)
    overrides the other arguments: that run again.
    """
    from sim.experiments.sweeps.runner import run_sweep

    out = Path(out)
    t0 = time.perf_counter()
    config = config or build_config(n_seeds, seed, episodes, eval_episodes)
    if ray_address is None:
        workers = workers or min(2, os.cpu_count() or 1)
    points = sweep_points(config)
    _log(f"{len(config['settings'])} settings x {len(config['protocols'])} protocols x "
         f"{len(config['training_seeds'])} seeds, plus {len(config['baselines'])} baselines per setting: "
         f"{len(points)} points", progress)
    sweep = run_sweep(points, out / "sweep", ray_address=ray_address, workers=workers, progress=progress)
    results = _job_results(config, points, sweep.records)
    t_jobs = time.perf_counter() - t0
    summary, curves = aggregate(config, results)
    files = write_outputs(out, config, summary, curves)
    wall = time.perf_counter() - t0
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    timing = {"wall_s": wall, "jobs_s": t_jobs, "workers": sweep.workers, "cpu_count": os.cpu_count(),
              "points": sweep.points, "points_run": sweep.ran, "points_already_finished": sweep.already_done,
              "batch_size": sweep.batch_size, "executor": sweep.executor,
              # per-point wall time (inflated when other processes compete for the cores) and CPU time
              "train_job_wall_s": sum(r["seconds"] for r in results if r["kind"] == "train"),
              "train_job_cpu_s": sum(r["cpu_seconds"] for r in results if r["kind"] == "train"),
              "baseline_job_wall_s": sum(r["seconds"] for r in results if r["kind"] == "baseline"),
              "baseline_job_cpu_s": sum(r["cpu_seconds"] for r in results if r["kind"] == "baseline"),
              "training_steps": sum(r["steps"] for r in results if r["kind"] == "train"),
              "load_average_1min_at_end": load}
    (out / "timing.json").write_text(json.dumps(timing, indent=2, sort_keys=True) + "\n")
    _log(f"done in {wall:.1f} s; wrote {', '.join(p.name for p in files)} and timing.json into {out}", progress)
    return {"summary": summary, "timing": timing, "files": [*files, out / "timing.json"], "sweep": sweep}


def replot(out: str | Path) -> list[Path]:
    """Redraw the figures and tables of an earlier run from its summary.json and learning_curves.npz."""
    from sim.experiments import figures
    _, summary, curves = load_outputs(Path(out))
    return figures.write_all(Path(out), summary, curves)
