"""``tuav sweep SPEC.yaml --out DIR``: train and evaluate every point of a sweep spec, resumably,
on every local core or on a Ray cluster (``--ray-address auto|HOST:PORT``)."""

from __future__ import annotations

import argparse

from companion.core.errors import UserError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", help="sweep spec YAML (docs/sweeps.md)")
    p.add_argument("--out", required=True, help="output folder; run again with the same folder to resume")
    p.add_argument("--ray-address", default=None, metavar="auto|HOST:PORT",
                   help="run on this Ray cluster (pip install 'tuav[cluster]'); default: local processes")
    p.add_argument("--workers", type=int, default=None, help="local worker processes (default: every core)")
    p.add_argument("--batch-size", type=int, default=None,
                   help="points per task (default: chosen from the points' estimated cost, docs/sweeps.md)")
    p.add_argument("--list", action="store_true", help="only list the points (key, labels) and exit")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")


def run(args: argparse.Namespace) -> int:
    from sim.experiments.sweeps.runner import run_sweep
    from sim.experiments.sweeps.spec import expand, load_spec

    for name in ("workers", "batch_size"):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise UserError(f"--{name.replace('_', '-')}: expected a positive number, got {v}")
    if args.ray_address is not None and args.workers is not None:
        raise UserError("--workers: only for local runs; a Ray cluster uses its own CPUs")
    points = expand(load_spec(args.spec))
    if args.list:
        for p in points:
            labels = " ".join(f"{k}={v}" for k, v in p.labels.items())
            print(f"{p.key} {p.config['policy']} seed={p.config['seed']} {labels}")
        return 0
    report = run_sweep(points, args.out, ray_address=args.ray_address, workers=args.workers,
                       batch_size=args.batch_size, progress=not args.quiet)
    print(f"{report.out / 'results.csv'}: {report.points} points ({report.ran} run now, "
          f"{report.already_done} already finished), {report.wall_s:.1f} s on {report.executor}")
    return 0
