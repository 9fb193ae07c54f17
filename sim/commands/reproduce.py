"""``tuav reproduce``: regenerate the paper's Fig. 3-5 and the results table from nothing (the shipped
sweep spec sim/experiments/sweeps/reproduce.yaml, run like any ``tuav sweep``, then aggregated)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from companion.core.errors import UserError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seeds", type=int, default=5, help="training seeds per protocol and setting (default 5)")
    p.add_argument("--out", default="results", help="output folder (default results/)")
    p.add_argument("--episodes", type=int, default=None,
                   help="training episodes per run (default: the mission's, 50,000; the eps schedule is stretched)")
    p.add_argument("--eval-episodes", type=int, default=10_000,
                   help="common evaluation episodes per setting (default 10,000)")
    p.add_argument("--seed", type=int, default=0,
                   help="base seed: training seeds are seed..seed+K-1, evaluation conditions use seed (default 0)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: 2, or 1 on one core)")
    p.add_argument("--ray-address", default=None, metavar="auto|HOST:PORT",
                   help="run the points on this Ray cluster (pip install 'tuav[cluster]'), as tuav sweep does")
    p.add_argument("--config", default=None, help="run again from an earlier run's config.json (other options ignored)")
    p.add_argument("--replot", action="store_true",
                   help="only redraw figures and tables from --out's summary.json and learning_curves.npz")
    p.add_argument("--quiet", action="store_true", help="no progress output on stderr")


def run(args: argparse.Namespace) -> int:
    from sim.experiments import reproduce
    out = Path(args.out)
    if args.replot:
        if not (out / "summary.json").exists():
            raise UserError(f"{out}: no summary.json to redraw from (run tuav reproduce --out {out} first)")
        for p in reproduce.replot(out):
            print(p)
        return 0
    for name in ("seeds", "eval_episodes", "episodes", "workers"):
        v = getattr(args, name)
        if v is not None and v < (2 if name == "eval_episodes" else 1):
            raise UserError(f"--{name.replace('_', '-')}: expected a positive number, got {v}")
    config = None
    if args.config:
        try:
            config = json.loads(Path(args.config).read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise UserError(f"{args.config}: cannot read a reproduce config ({e})") from None
        if not isinstance(config, dict) or config.get("format") != "tuav-reproduce-config":
            raise UserError(f"{args.config}: not a tuav reproduce config.json")
    res = reproduce.run_reproduction(out, n_seeds=args.seeds, seed=args.seed, episodes=args.episodes,
                                     eval_episodes=args.eval_episodes, workers=args.workers,
                                     progress=not args.quiet, config=config, ray_address=args.ray_address)
    for p in res["files"]:
        print(p)
    return 0
