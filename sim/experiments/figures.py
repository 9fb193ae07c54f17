"""Figures (matplotlib, Agg) and tables (Markdown, CSV) of a reproduction run.

Everything here reads the run's ``summary`` (sim.experiments.reproduce.aggregate) and learning curves only, so
``tuav reproduce --replot`` redraws them without training again.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

SMOOTH_EPISODES_FRACTION = 50  # smoothing window: 1/50 of the training run (1,000 of 50,000 episodes)
COLOURS = {"q-paper": "#1f77b4", "q-decay": "#d62728", "random": "#7f7f7f", "static": "#bcbd22",
           "oracle": "#2ca02c", "no-charge": "#000000"}
FALLBACK = ("#9467bd", "#8c564b", "#e377c2", "#17becf")
PNG_META = {"Software": None}  # keep the PNGs byte-identical across matplotlib builds' metadata


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def policy_label(name: str, summary: dict) -> str:
    if name.startswith("q-"):
        p = name[2:]
        if p == "paper":
            return "Q-learning (paper protocol)"
        if p == summary["default_protocol"]:
            return f"Q-learning (improved protocol '{p}')"
        return f"Q-learning ({p} protocol)"
    return {"random": "random", "static": "static (centre)", "oracle": "oracle", "no-charge": "no charging"}[name]


def policy_order(summary: dict) -> list[str]:
    return [f"q-{p}" for p in summary["protocols"]] + list(summary["baselines"])


def _colour(name: str, i: int) -> str:
    return COLOURS.get(name, FALLBACK[i % len(FALLBACK)])


def _settings(summary: dict, figure: str) -> list[dict]:
    return [s for s in summary["settings"] if figure in s["figures"]]


def _smooth(y: np.ndarray, window: int) -> np.ndarray:
    window = max(1, min(window, y.shape[-1]))
    kernel = np.ones(window) / window
    return np.apply_along_axis(lambda r: np.convolve(r, kernel, mode="valid"), -1, np.atleast_2d(y))


# ---------------------------------------------------------------- Fig. 3


def plot_training(summary: dict, curves: dict[str, np.ndarray], path: Path) -> Path:
    plt = pyplot()
    sets = _settings(summary, "fig3")
    fig, axes = plt.subplots(1, len(sets), figsize=(5.2 * len(sets), 4.2), sharey=True, squeeze=False)
    k = len(summary["training_seeds"])
    for ax, st in zip(axes[0], sets, strict=True):
        for i, p in enumerate(summary["protocols"]):
            tr = st["training"][p]
            binned = curves[f"{st['key']}|{p}"]  # [K, bins]
            bin_ep = tr["curve_bin_episodes"]
            window_bins = max(1, tr["episodes"] // SMOOTH_EPISODES_FRACTION // bin_ep)
            sm = _smooth(binned, window_bins)  # [K, bins - w + 1]
            x = (np.arange(sm.shape[1]) + window_bins / 2.0) * bin_ep
            mean = sm.mean(axis=0)
            name = f"q-{p}"
            ax.plot(x, mean, color=_colour(name, i), lw=1.6, label=policy_label(name, summary))
            if k > 1:
                se = sm.std(axis=0, ddof=1) / np.sqrt(k)
                ax.fill_between(x, mean - se, mean + se, color=_colour(name, i), alpha=0.2, lw=0)
            ez = tr["eps_zero_episode"]
            j = int(np.clip(np.searchsorted(x, ez), 0, x.size - 1))
            ax.plot([x[j]], [mean[j]], "o", color=_colour(name, i), ms=7, mec="k")
        ez = st["training"][summary["protocols"][0]]["eps_zero_episode"]
        ax.axvline(ez, color="k", ls=":", lw=1)
        ax.annotate(f"ε = 0 from episode {ez:,}", xy=(ez, 0.04), xycoords=("data", "axes fraction"),
                    xytext=(-6, 0), textcoords="offset points", ha="right", fontsize=8)
        for b in ("oracle", "random"):
            ax.axhline(st["policies"][b]["mean_min"], color=_colour(b, 0), ls="--", lw=1,
                       label=f"{policy_label(b, summary)} (evaluated)")
        ax.set_title(f"{st['scenario']} (Pt = {st['pt_w']:g} W)")
        ax.set_xlabel("training episode")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("mean flying time of the rUAVs (min)")
    axes[0][0].legend(fontsize=8, loc="upper left")
    ep = sets[0]["training"][summary["protocols"][0]]["episodes"]
    fig.suptitle(f"Fig. 3: flying time during training (moving mean over {max(1, ep // SMOOTH_EPISODES_FRACTION):,} "
                 f"episodes; mean ± SE over {k} seed{'s' if k > 1 else ''}; dot: exploration rate reaches 0)")
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata=PNG_META)
    plt.close(fig)
    return path


# ---------------------------------------------------------------- Fig. 4 and 5


def _bars(summary: dict, sets: list[dict], xlabels: list[str], title: str, xlabel: str, path: Path) -> Path:
    """Left: mean flying time ± SE; right: the paired gain over no charging ± its paired SE."""
    plt = pyplot()
    names = policy_order(summary)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13, 5.2))
    width = 0.8 / len(names)
    x = np.arange(len(sets))
    lo = min(st["policies"][n]["mean_min"] - st["policies"][n]["se_min"] for st in sets for n in names)
    hi = max(st["policies"][n]["mean_min"] + st["policies"][n]["se_min"] for st in sets for n in names)
    gain_names = [n for n in names if n != "no-charge"]
    gw = 0.8 / len(gain_names)
    for i, n in enumerate(names):
        means = [st["policies"][n]["mean_min"] for st in sets]
        ses = [st["policies"][n]["se_min"] for st in sets]
        ax1.bar(x + (i - (len(names) - 1) / 2) * width, means, width, yerr=ses, capsize=2,
                color=_colour(n, i), label=policy_label(n, summary), edgecolor="k", lw=0.4)
    for i, n in enumerate(gain_names):
        g = [st["policies"][n]["vs"]["no-charge"]["diff_min"] for st in sets]
        e = [st["policies"][n]["vs"]["no-charge"]["se_min"] for st in sets]
        ax2.bar(x + (i - (len(gain_names) - 1) / 2) * gw, g, gw, yerr=e, capsize=2,
                color=_colour(n, names.index(n)), label=policy_label(n, summary), edgecolor="k", lw=0.4)
    pad = 0.15 * (hi - lo) + 0.05
    ax1.set_ylim(lo - pad, hi + pad)
    ax1.set_ylabel("mean flying time of the rUAVs (min)\n(axis does not start at 0)")
    ax1.set_title("mean flying time ± SE")
    ax2.set_ylabel("gain over no charging (min)")
    ax2.set_title("paired gain over no charging ± paired SE")
    ax2.axhline(0, color="k", lw=0.8)
    for ax in (ax1, ax2):
        ax.set_xticks(x, xlabels)
        ax.set_xlabel(xlabel)
        ax.grid(axis="y", alpha=0.3)
    handles, labels = ax1.get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(names), fontsize=9, frameon=False)
    k = len(summary["training_seeds"])
    fig.suptitle(f"{title} ({summary['eval_episodes']:,} common evaluation episodes; Q-learning over {k} "
                 f"training seed{'s' if k > 1 else ''})")
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    fig.savefig(path, dpi=110, metadata=PNG_META)
    plt.close(fig)
    return path


def plot_policies(summary: dict, path: Path) -> Path:
    sets = _settings(summary, "fig4")
    return _bars(summary, sets, [s["scenario"] for s in sets],
                 f"Fig. 4: policies per scenario (Pt = {sets[0]['pt_w']:g} W)", "scenario", path)


def plot_power(summary: dict, path: Path) -> Path:
    sets = sorted(_settings(summary, "fig5"), key=lambda s: s["pt_w"])
    return _bars(summary, sets, [f"{s['pt_w']:g}" for s in sets],
                 f"Fig. 5: {sets[0]['scenario']} at several transmit powers", "transmit power Pt (W)", path)


# ---------------------------------------------------------------- tables

CSV_COLUMNS = ["setting", "scenario", "pt_w", "policy", "label", "mean_min", "se_min"]
for _b in ("random", "static", "no-charge"):
    CSV_COLUMNS += [f"diff_vs_{_b}_min", f"se_vs_{_b}_min", f"z_vs_{_b}", f"better_than_{_b}_3se",
                    f"seeds_better_than_{_b}_3se", f"gain_vs_{_b}_pct"]
CSV_COLUMNS += ["oracle_gain_pct", "oracle_gain_pct_min_seed", "oracle_gain_pct_max_seed", "n_seeds"]


def table_rows(summary: dict) -> list[dict]:
    rows = []
    for st in summary["settings"]:
        for n in policy_order(summary):
            p = st["policies"][n]
            row = {"setting": st["key"], "scenario": st["scenario"], "pt_w": f"{st['pt_w']:g}", "policy": n,
                   "label": policy_label(n, summary), "mean_min": f"{p['mean_min']:.4f}",
                   "se_min": f"{p['se_min']:.4f}"}
            for b in ("random", "static", "no-charge"):
                v = p["vs"].get(b)
                keys = [f"diff_vs_{b}_min", f"se_vs_{b}_min", f"z_vs_{b}", f"better_than_{b}_3se",
                        f"seeds_better_than_{b}_3se", f"gain_vs_{b}_pct"]
                if v is None:
                    row.update(dict.fromkeys(keys, ""))
                else:
                    row.update(zip(keys, [f"{v['diff_min']:.4f}", f"{v['se_min']:.4f}", f"{v['z']:.1f}",
                                          "yes" if v["better_3se"] else "no",
                                          f"{v['seeds_better_3se']}/{v['n_seeds']}", f"{v['gain_pct']:.2f}"],
                                   strict=True))
            per_seed = p["oracle_gain_pct_per_seed"]
            row.update({"oracle_gain_pct": f"{p['oracle_gain_pct']:.1f}",
                        "oracle_gain_pct_min_seed": f"{min(per_seed):.1f}",
                        "oracle_gain_pct_max_seed": f"{max(per_seed):.1f}",
                        "n_seeds": str(len(per_seed)) if p["kind"] == "learned" else ""})
            rows.append(row)
    return rows


def write_csv(summary: dict, path: Path) -> Path:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, lineterminator="\n")
    w.writeheader()
    w.writerows(table_rows(summary))
    path.write_text(buf.getvalue())
    return path


def _pm(v: dict | None) -> str:
    if v is None:
        return "—"
    mark = " ✔" if v["better_3se"] else (" ✘" if v["worse_3se"] else " ≈")
    return f"{v['diff_min']:+.3f} ± {v['se_min']:.3f}{mark}"


def claims_rows(summary: dict) -> list[list[str]]:
    claims = summary["paper_claims"]
    fig4 = _settings(summary, "fig4")
    protos = summary["protocols"]
    rows = []
    for p in protos:
        parts = [f"{s['scenario'][-1]}: {s['training'][p]['start_mean_min']:.1f} → "
                 f"{s['training'][p]['end_mean_min']:.1f}" for s in fig4]
        w = fig4[0]["training"][p]["window_episodes"]
        rows.append([f"flying time during training, first → last {w:,} episodes ({p} protocol), per scenario",
                     f"{claims['training_start_min']} → {claims['training_end_min']} min", "; ".join(parts) + " min"])
    for b in ("random", "static"):
        for p in protos:
            parts = []
            for s in fig4:
                v = s["policies"][f"q-{p}"]["vs"][b]
                parts.append(f"{s['scenario'][-1]}: {v['diff_min']:+.3f} ± {v['se_min']:.3f} min "
                             f"({'yes' if v['better_3se'] else 'NO'}, {v['seeds_better_3se']}/{v['n_seeds']} seeds)")
            rows.append([f"Q-learning ({p}) beats {b} by > 3 paired SE at 35 W, per scenario",
                         "\"significantly outperforms\"", "; ".join(parts)])
    fig5 = sorted(_settings(summary, "fig5"), key=lambda s: s["pt_w"])
    for p in protos:
        parts = []
        for s in fig5:
            q = s["policies"][f"q-{p}"]["vs"]
            ok = q["random"]["better_3se"] and q["static"]["better_3se"]
            parts.append(f"{s['pt_w']:g} W: {'yes' if ok else 'NO'}")
        if fig5:
            rows.append([(f"Q-learning ({p}) beats both random and static by > 3 paired SE, {fig5[0]['scenario']}, "
                         "per transmit power"), "more effective than the baselines, more so at higher power",
                         "; ".join(parts)])
    p55 = [s for s in fig5 if s["pt_w"] == 55.0]
    if p55:
        s = p55[0]
        for b, key in (("random", "gain_vs_random_pct_55w"), ("static", "gain_vs_static_pct_55w")):
            parts = [f"{p}: {s['policies'][f'q-{p}']['vs'][b]['gain_pct']:+.2f} %" for p in protos]
            rows.append([f"flying-time gain of Q-learning over {b}, {s['scenario']} at 55 W",
                         f"{claims[key]:g} %", "; ".join(parts)])
    for p in protos:
        parts = [f"{s['scenario'][-1]}: {s['policies'][f'q-{p}']['oracle_gain_pct']:.0f} %" for s in fig4]
        rows.append([f"share of the oracle's gain over no charging, Q-learning ({p}), 35 W", "(not in the paper)",
                     "; ".join(parts)])
    return rows


def write_markdown(summary: dict, path: Path) -> Path:
    k = len(summary["training_seeds"])
    tr0 = summary["settings"][0]["training"][summary["protocols"][0]]
    lines = [
        "# Reproduction results",
        "",
        (f"Generated by `tuav reproduce`: {k} training seed(s) {summary['training_seeds']} per protocol and setting, "
        f"{tr0['episodes']:,} training episodes (ε = 0 from episode {tr0['eps_zero_episode']:,}), "
        f"{summary['eval_episodes']:,} common evaluation episodes per setting (conditions seed {summary['seed']})."),
        ("Errors are standard errors; a learned policy's SE combines the spread over training seeds and over "
        "evaluation episodes (docs/reproduction.md). Differences are paired (same episodes). "
        "✔ = better by more than 3 paired SE, ✘ = worse by more than 3, ≈ = within 3."),
        "",
        "## The paper's claims beside ours",
        "",
        "| claim | paper | ours |",
        "|---|---|---|",
    ]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in claims_rows(summary)]
    lines += [
        "",
        "## Every policy in every setting",
        "",
        ("Flying time in minutes (mean over the rUAVs of an episode, then over episodes). "
        "\"vs X\": paired difference to X ± SE. \"seeds\": training seeds whose own paired difference "
        "exceeds 3 of its SEs. \"oracle gain\": (policy - no charging) / (oracle - no charging)."),
        "",
        ("| setting | policy | mean ± SE | vs random | vs static | gain vs random | gain vs static "
        "| seeds > random / > static | oracle gain |"),
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for st in summary["settings"]:
        for n in policy_order(summary):
            p = st["policies"][n]
            vr, vs = p["vs"].get("random"), p["vs"].get("static")
            seeds = (f"{vr['seeds_better_3se']}/{vr['n_seeds']} / {vs['seeds_better_3se']}/{vs['n_seeds']}"
                     if p["kind"] == "learned" else "")
            gr = f"{vr['gain_pct']:+.2f} %" if vr else "—"
            gs = f"{vs['gain_pct']:+.2f} %" if vs else "—"
            lines.append(f"| {st['key']} | {policy_label(n, summary)} | {p['mean_min']:.3f} ± {p['se_min']:.3f} "
                         f"| {_pm(vr)} | {_pm(vs)} | {gr} | {gs} | {seeds} | {p['oracle_gain_pct']:.0f} % |")
    lines.append("")
    path.write_text("\n".join(lines))
    return path


def write_all(out: Path, summary: dict, curves: dict[str, np.ndarray]) -> list[Path]:
    out = Path(out)
    return [
        plot_training(summary, curves, out / "fig3_training.png"),
        plot_policies(summary, out / "fig4_policies.png"),
        plot_power(summary, out / "fig5_power.png"),
        write_markdown(summary, out / "results_table.md"),
        write_csv(summary, out / "results_table.csv"),
    ]
