"""``tuav fleet-reproduce``: the fleet table and figures (beyond the paper).

Per fleet mission: the learners (the joint table where it fits, the DQN where asked) over several
training seeds, every baseline, on the same common evaluation episodes; the table (mean and minimum
flying time, Jain's index, harvested energy, paired differences of the learned policy against each
baseline with their standard errors) and three figures: a bar chart of every policy per mission, the
learning curves, and one episode (the grid, the chargers' paths, the rUAVs' batteries over time).
Learned results are averaged over the seeds per episode (the paired SE is that of the seed-averaged
per-episode differences; each seed's own figure is in the JSON).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.core.mission import load_mission
from sim.evaluate.baselines import FLEET_POLICY_NAMES
from sim.evaluate.fleet import METRICS, FleetResult, evaluate_fleet, sample_fleet_conditions
from sim.learn import joint_tabular as tabular
from sim.learn.registry import TRAINERS as NETWORK_TRAINERS
from sim.model.reference import model_arrays

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "mission_configs"
POLICY_DIR = ROOT / "policies" / "fleet"  # where the first seed's network policy ships
# mission -> learner (D): the residual network on every mission. It starts from most-battery-first and
# falls back to it; the joint table, where it fits (pair-3x3-dropout), trails most-battery-first: its
# battery levels hide the order most-battery-first claims by, and its state has no clock for the drop-out.
NETWORK_LEARNERS = tuple(NETWORK_TRAINERS)
LEARNERS = {"fleet-2x6": "residual", "city-10x10": "residual", "mobile-5x5": "residual",
            "pair-3x3-dropout": "residual"}
EPISODE_TOP_RUAV = {"mobile-5x5": 0}  # the episode picture's rUAV of most battery (default: the last)


@dataclass
class MissionRun:
    name: str
    learner: str
    seeds: list[int]
    train_seconds: list[float] = field(default_factory=list)
    curves: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    kept: list[int | None] = field(default_factory=list)  # the training episode of each seed's kept network
    results: dict[str, FleetResult] = field(default_factory=dict)
    per_seed: list[FleetResult] = field(default_factory=list)
    summary: dict = field(default_factory=dict)
    first_policy: object = None  # the first seed's learned policy (for the episode picture)


def _mean_se(x: np.ndarray) -> tuple[float, float]:
    return float(x.mean()), float(x.std(ddof=1) / np.sqrt(x.size))


def run_mission(name: str, seeds: list[int], eval_episodes: int, dqn_episodes: int | None, table_episodes: int | None,
                learner: str | None = None, log=print, policy_dir: Path = POLICY_DIR) -> MissionRun:
    mission = load_mission(CONFIGS / f"{name}.yaml")
    learner = learner or LEARNERS.get(name, "residual")
    run = MissionRun(name, learner, list(seeds))
    cond = sample_fleet_conditions(mission, eval_episodes, 0)
    fa = model_arrays(mission)
    for seed in seeds:
        t0 = time.perf_counter()
        if learner == "table":
            r = tabular.train_table(mission, "decay", seed=seed, episodes=table_episodes)
            policy = r.q
            k = np.arange(r.episode_flying_time_min.size)
            chunk = max(1, k.size // 50)
            curve = (k[::chunk], np.array([r.episode_flying_time_min[i:i + chunk].mean() for i in k[::chunk]]))
            run.kept.append(None)
        else:
            r = NETWORK_TRAINERS[learner](mission, seed=seed, episodes=dqn_episodes)
            policy = r.network
            curve = (r.curve_episodes, r.curve_greedy_min)
            run.kept.append(r.metadata.get("kept_evaluation_episode"))
        run.train_seconds.append(time.perf_counter() - t0)
        if run.first_policy is None:
            run.first_policy = policy
            if learner in NETWORK_LEARNERS:
                from companion.core.network_policy import save_network_policy

                policy_dir.mkdir(parents=True, exist_ok=True)
                save_network_policy(policy_dir / f"{name}-{learner}-seed{seed}.npz", policy, mission,
                                    r.metadata)
        run.curves.append(curve)
        run.per_seed.append(evaluate_fleet(mission, policy, cond, fa=fa, occupancy=True))
        log(f"{name}: {learner} seed {seed}: {run.train_seconds[-1]:.0f} s, "
            f"{run.per_seed[-1].metric('mean_min').mean():.3f} min")
    ft = np.mean([r.flying_time_min for r in run.per_seed], axis=0)
    hv = np.mean([r.harvested_wh for r in run.per_seed], axis=0)
    occupied = np.sum([r.occupied for r in run.per_seed], axis=0)  # the seeds' charger-steps pooled
    bound = np.sum([r.bound for r in run.per_seed], axis=0)
    run.results["learned"] = FleetResult(ft, hv, run.per_seed[0].steps, occupied, bound)
    for pol in FLEET_POLICY_NAMES:
        run.results[pol] = evaluate_fleet(mission, pol, cond, fa=fa, occupancy=True)
    run.summary = summarise(run, mission)
    return run


def summarise(run: MissionRun, mission) -> dict:
    out = {"mission": run.name, "learner": run.learner, "seeds": run.seeds, "n_chargers": mission.n_chargers,
           "n_ruavs": mission.n_ruavs, "eval_episodes": int(run.results["learned"].flying_time_min.shape[0]),
           "train_seconds": [round(s, 1) for s in run.train_seconds], "policies": {}, "learned_vs": {},
           "learned_per_seed_mean_min": [float(r.metric("mean_min").mean()) for r in run.per_seed]}
    for name, r in run.results.items():
        out["policies"][name] = {m: dict(zip(("mean", "se"), _mean_se(r.metric(m)), strict=True)) for m in METRICS}
        out["policies"][name]["occupancy_share"] = r.occupancy_share
    learned = run.results["learned"]
    for name in FLEET_POLICY_NAMES:
        out["learned_vs"][name] = {
            m: dict(zip(("diff", "se"), _mean_se(learned.metric(m) - run.results[name].metric(m)), strict=True))
            for m in METRICS}
    nc = run.results["no-charge"].metric("mean_min").mean()
    mbf = run.results["most-battery-first"].metric("mean_min").mean()
    out["share_of_most_battery_first_gain"] = float((learned.metric("mean_min").mean() - nc) / (mbf - nc))
    out["curves"] = [{"seed": s, "episodes": [int(x) for x in c[0]], "mean_min": [float(y) for y in c[1]],
                      **({} if kept is None else {"kept_episode": int(kept)})}
                     for s, c, kept in zip(run.seeds, run.curves, run.kept, strict=True)]
    return out


def table_markdown(summaries: list[dict]) -> str:
    lines = ["# Fleet results (beyond the paper)", "",
             ("Mean and minimum flying time per episode (min), Jain's index of the flying times, harvested energy "
             "(Wh), occupancy share (charger-steps directly over a live rUAV over the occupancy bound's, "
             "docs/fleets.md); `learned` is averaged over the training seeds per episode. `learned - x`: paired "
             "difference in mean flying time ± its SE; **bold** beyond 3 SE. Regenerate: `tuav fleet-reproduce`."),
             ""]
    for s in summaries:
        lines += [(f"## {s['mission']} ({s['n_chargers']} chargers, {s['n_ruavs']} rUAVs; learner {s['learner']}, "
                  f"seeds {s['seeds']}, {s['eval_episodes']} common episodes)"), "",
                  "| policy | mean min | min min | Jain | harvested Wh | occupancy share "
                  "| learned - policy (mean min) |",
                  "|---|---|---|---|---|---|---|"]
        for name, v in s["policies"].items():
            diff = ""
            if name in s["learned_vs"]:
                d = s["learned_vs"][name]["mean_min"]
                text = f"{d['diff']:+.3f} ± {d['se']:.3f}"
                diff = f"**{text}**" if abs(d["diff"]) > 3 * d["se"] else text
            share = v.get("occupancy_share")
            share = "-" if share is None else f"{100 * share:.2f} %"
            lines.append(f"| {name} | {v['mean_min']['mean']:.3f} ± {v['mean_min']['se']:.3f} | "
                         f"{v['min_min']['mean']:.3f} | {v['jain']['mean']:.4f} | {v['harvested_wh']['mean']:.3f} | "
                         f"{share} | {diff} |")
        lines += ["", f"Share of most-battery-first's gain over no-charge: "
                      f"{100 * s['share_of_most_battery_first_gain']:.1f} %. Per seed (mean min): "
                      + ", ".join(f"{x:.3f}" for x in s["learned_per_seed_mean_min"])
                      + f". Training time per seed (s, 2 shared cores): {s['train_seconds']}."
                      + _kept_note(s), ""]
    return "\n".join(lines)


def _kept_note(s: dict) -> str:
    """For the residual learner: at which training episode each seed's kept policy was evaluated (0: the
    untrained start, most-battery-first itself), and its gain there over that start."""
    if s["learner"] != "residual":
        return ""
    parts = []
    for c in s["curves"]:
        y = np.asarray(c["mean_min"])
        best = c["episodes"].index(c["kept_episode"]) if "kept_episode" in c else int(np.argmax(y))
        parts.append(f"{c['episodes'][best]} ({y[best] - y[0]:+.3f} min)")
    return (" Kept policy per seed: its evaluation at training episode (gain over most-battery-first on that "
            "seed's evaluation episodes; episode 0 is the untrained start, most-battery-first itself): "
            + ", ".join(parts) + ".")


def figures(summaries: list[dict], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    fig, axes = plt.subplots(1, len(summaries), figsize=(4.2 * len(summaries), 3.8), squeeze=False)
    for ax, sm in zip(axes[0], summaries, strict=True):
        names = ["learned", *FLEET_POLICY_NAMES]
        means = [sm["policies"][n]["mean_min"]["mean"] for n in names]
        ses = [sm["policies"][n]["mean_min"]["se"] for n in names]
        ax.bar(range(len(names)), means, yerr=ses, color=["C3"] + ["C0"] * (len(names) - 1))
        ax.set_xticks(range(len(names)), names, rotation=60, ha="right", fontsize=8)
        ax.set_ylim(min(means) - 0.5, max(means) + 0.3)
        ax.set_title(f"{sm['mission']} (learned: {sm['learner']})", fontsize=9)
        ax.set_ylabel("mean flying time (min)")
    fig.tight_layout()
    paths.append(out / "fleet_policies.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(1, len(summaries), figsize=(4.2 * len(summaries), 3.4), squeeze=False)
    for ax, sm in zip(axes[0], summaries, strict=True):
        if sm["learner"] == "residual":
            # Each seed evaluates on its own episodes, and its first evaluation is most-battery-first
            # there: the curves as gains over it, on the same episodes, are comparable across seeds.
            for c in sm["curves"]:
                y = np.asarray(c["mean_min"])
                ax.plot(c["episodes"], y - y[0], label=f"seed {c['seed']}", lw=1)
            ax.axhline(0.0, ls="--", color="k", lw=0.8, label="most-battery-first")
            ax.set_ylabel("greedy - most-battery-first (min)")
        else:
            for c in sm["curves"]:
                ax.plot(c["episodes"], c["mean_min"], label=f"seed {c['seed']}", lw=1)
            for ref_name, style in (("most-battery-first", "--"), ("static", ":")):
                ax.axhline(sm["policies"][ref_name]["mean_min"]["mean"], ls=style, color="k", lw=0.8,
                           label=ref_name)
            ax.set_ylabel("greedy mean flying time (min)" if sm["learner"] in NETWORK_LEARNERS
                          else "training mean flying time (min)")
        ax.set_xlabel("training episodes")
        ax.set_title(sm["mission"], fontsize=9)
        ax.legend(fontsize=6)
    fig.tight_layout()
    paths.append(out / "fleet_learning_curves.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def episode_figure(mission_name: str, policy, out: Path, battery=None, key: int = 0) -> Path:
    """One episode: the grid with the chargers' paths and the rUAVs' cells, the batteries over time, and
    the energy harvested so far against most-battery-first's on the same episode (where they part is
    what the learner does differently). Default batteries: 62 .. 98 Wh, the most for the rUAV that
    ``EPISODE_TOP_RUAV`` names (mobile-5x5: the path rUAV that moves every 3 steps), else the last."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sim.model.fleet_episode import simulate_fleet_episode

    mission = load_mission(CONFIGS / f"{mission_name}.yaml")
    k = mission.n_chargers
    cells = [(0, 0), (mission.grid.rows - 1, mission.grid.cols - 1), (0, mission.grid.cols - 1)][:k]
    if battery is None:
        battery = list(np.linspace(62.0, 98.0, mission.n_ruavs))
        top = EPISODE_TOP_RUAV.get(mission_name, mission.n_ruavs - 1)
        battery[top], battery[-1] = battery[-1], battery[top]
    ep = simulate_fleet_episode(mission, policy, battery, cells, key=key)
    ref_ep = simulate_fleet_episode(mission, "most-battery-first", battery, cells, key=key)
    fig, (a1, a2, a3) = plt.subplots(1, 3, figsize=(15, 4.2))
    g = mission.grid
    for r in range(g.rows + 1):
        a1.axhline(r, color="0.85", lw=0.5)
    for c in range(g.cols + 1):
        a1.axvline(c, color="0.85", lw=0.5)
    first = ep["steps"][0]["ruav_cells"]
    for i, (r, c) in enumerate(first):
        a1.plot(c + 0.5, r + 0.5, "s", color="C2", ms=9)
        a1.text(c + 0.5, r + 0.5, str(i), color="w", ha="center", va="center", fontsize=7)
    for j, path in enumerate(ep["charger_paths"]):
        xs = np.array([c for _, c in path]) + 0.5 + 0.08 * j
        ys = np.array([r for r, _ in path]) + 0.5 + 0.08 * j
        a1.plot(xs, ys, "-", color=f"C{j}", lw=1, alpha=0.7, label=f"charger {j}")
        a1.plot(xs[0], ys[0], "o", color=f"C{j}")
    a1.set_xlim(0, g.cols)
    a1.set_ylim(0, g.rows)
    a1.set_aspect("equal")
    label = Path(ep["policy"]).stem if str(ep["policy"]).endswith(".npz") else ep["policy"]
    a1.set_title(f"{mission_name}: chargers' paths ({label})\nsquares: rUAVs' start cells", fontsize=9)
    a1.legend(fontsize=7, loc="upper right")
    t = np.array([s["t_s"] for s in ep["steps"]]) / 60.0
    b = np.array([s["battery_wh"] for s in ep["steps"]])
    for i in range(b.shape[1]):
        a2.plot(t, b[:, i], lw=1, label=f"rUAV {i}" if b.shape[1] <= 8 else None)
    a2.set_xlabel("minutes")
    a2.set_ylabel("battery (Wh)")
    a2.set_title(f"batteries; mean flying time {ep['mean_flying_time_min']:.2f} min", fontsize=9)
    if b.shape[1] <= 8:
        a2.legend(fontsize=7)
    for e, name, style in ((ep, label, "-"), (ref_ep, "most-battery-first", "--")):
        te = np.array([st["t_s"] for st in e["steps"]]) / 60.0
        a3.plot(te, np.cumsum([st["harvested_wh"] for st in e["steps"]]), style, lw=1,
                label=f"{name}: mean flying time {e['mean_flying_time_min']:.2f} min")
    a3.set_xlabel("minutes")
    a3.set_ylabel("harvested so far (Wh, all rUAVs)")
    a3.set_title("the same episode under most-battery-first", fontsize=9)
    a3.legend(fontsize=7)
    fig.tight_layout()
    path = out / f"fleet_episode_{mission_name}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def reproduce(out: Path, missions: list[str], seeds: list[int], eval_episodes: int, dqn_episodes: int | None,
              table_episodes: int | None, log=print, network_learner: str = "residual",
              policy_dir: Path = POLICY_DIR) -> dict:
    """Train, evaluate and write ``fleet_<mission>.json`` per mission, then render everything in ``out``;
    ``network_learner`` (residual | dqn | dqfd) trains the missions whose learner is a network; the first
    seed's network policy goes to ``policy_dir``."""
    out.mkdir(parents=True, exist_ok=True)
    for m in missions:
        learner = network_learner if LEARNERS.get(m, "residual") in NETWORK_LEARNERS else None
        run = run_mission(m, seeds, eval_episodes, dqn_episodes, table_episodes, learner=learner, log=log,
                          policy_dir=policy_dir)
        run.summary["dqn_episodes"] = dqn_episodes
        run.summary["table_episodes"] = table_episodes
        (out / f"fleet_{m}.json").write_text(json.dumps(run.summary, indent=1) + "\n")
    return render(out, policy_dir)


def render(out: Path, policy_dir: Path = POLICY_DIR) -> dict:
    """The table and the figures from every ``fleet_<mission>.json`` in ``out`` (missions may be run apart;
    the episode pictures fly the first seed's policy from ``policy_dir``)."""
    order = {m: i for i, m in enumerate(LEARNERS)}
    summaries = sorted((json.loads(p.read_text()) for p in out.glob("fleet_*.json") if p.name != "fleet_results.json"),
                       key=lambda s: order.get(s["mission"], 99))
    (out / "fleet_table.md").write_text(table_markdown(summaries) + "\n")
    (out / "fleet_results.json").write_text(json.dumps({"missions": [
        {k: v for k, v in s.items() if k != "curves"} for s in summaries]}, indent=1) + "\n")
    figures(summaries, out)
    for s in summaries:
        policy = policy_dir / f"{s['mission']}-{s['learner']}-seed{s['seeds'][0]}.npz"
        if s["learner"] in NETWORK_LEARNERS and policy.exists():
            episode_figure(s["mission"], str(policy), out)
        elif s["learner"] == "table":
            mission = load_mission(CONFIGS / f"{s['mission']}.yaml")
            q = tabular.train_table(mission, "decay", seed=s["seeds"][0], episodes=s.get("table_episodes")).q
            episode_figure(s["mission"], q, out)
    return {"missions": summaries}
