"""Run a sweep: skip the finished points, batch the rest, run them on an executor, store each as it
arrives, then assemble the results table from the store.

Output folder::

    DIR/points/KEY.npz   one finished point (config, metrics, per-episode values; sim.experiments.sweeps.store)
    DIR/points.json      the sweep's points in order (key, labels), written before anything runs
    DIR/results.csv      the tidy table, one row per point, written once every point is finished
    DIR/timing.json      this invocation's wall time, points run and skipped, batch size, executor
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.core.errors import UserError
from sim.experiments.sweeps import batching
from sim.experiments.sweeps.executors import make_executor
from sim.experiments.sweeps.spec import Point, code_fingerprint
from sim.experiments.sweeps.store import PointStore, atomic_write_bytes, rows, write_csv


@dataclass
class SweepReport:
    points: int
    already_done: int  # finished before this invocation: skipped
    ran: int
    batch_size: int
    tasks: int
    workers: int
    executor: str
    wall_s: float
    out: Path
    records: dict[str, dict[str, Any]] = field(repr=False, default_factory=dict)  # key -> record, every point
    table: list[dict[str, Any]] = field(repr=False, default_factory=list)


def _log(msg: str, progress: bool) -> None:
    if progress:
        print(f"[sweep] {msg}", file=sys.stderr, flush=True)


def run_sweep(points: list[Point], out: str | Path, *, ray_address: str | None = None, use_ray: bool = False,
              workers: int | None = None, batch_size: int | None = None, progress: bool = True) -> SweepReport:
    """Finish every point of ``points`` into ``out`` (resuming whatever is there) and return the table.

    ``ray_address`` (``auto`` or ``HOST:PORT``) runs on that Ray cluster; ``use_ray`` on the Ray
    this process has already initialised; otherwise a local pool of ``workers`` (default: every core).
    """
    out = Path(out)
    t0 = time.perf_counter()
    store = PointStore(out / "points").open()
    atomic_write_bytes(out / "points.json", (json.dumps(
        [{"key": p.key, "labels": p.labels, "policy": p.config["policy"], "seed": p.config["seed"]} for p in points],
        indent=1, sort_keys=True) + "\n").encode())
    done = store.finished()
    todo = [p for p in points if p.key not in done]
    already = len(points) - len(todo)
    ran = 0
    with make_executor(ray_address, workers, use_ray) as ex:
        tasks = batching.batches(todo, ex.workers, batch_size)
        size = max((len(t) for t in tasks), default=0)
        _log(f"{len(points)} points: {already} already finished, {len(todo)} to run in {len(tasks)} task(s) of "
             f"up to {size} on {ex.description}", progress)
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(points), initial=already, unit="pt", desc="sweep", file=sys.stderr,
                       dynamic_ncols=True, mininterval=0.5)
        try:
            code = code_fingerprint()
            for records in ex.run([[p.config for p in t] for t in tasks]):
                for rec in records:
                    if rec["code"] != code:  # a cluster node with another checkout: its numbers are not ours
                        raise UserError(f"sweep: host {rec['timing']['host']} runs other tuav code ({rec['code']}, "
                                        f"here {code}); install the same version on every node")
                    store.write(rec)
                ran += len(records)
                if bar is not None:
                    bar.update(len(records))
        except KeyboardInterrupt:
            _log(f"interrupted: {already + ran} of {len(points)} points finished and kept in {store.folder}; "
                 "run the same command again to finish the rest", True)  # even when quiet: what was kept
            raise
        finally:
            if bar is not None:
                bar.close()
    finished = store.finished()
    missing = [p.key for p in points if p.key not in finished]
    if missing:  # cannot happen unless the store is changed under us; never write a partial table
        raise RuntimeError(f"{len(missing)} point(s) not finished after the sweep: {missing[:3]}")
    records = {p.key: store.read(p.key) for p in points}
    table = rows(points, records)
    write_csv(out / "results.csv", table)
    wall = time.perf_counter() - t0
    report = SweepReport(points=len(points), already_done=already, ran=ran, batch_size=size, tasks=len(tasks),
                         workers=ex.workers, executor=ex.description, wall_s=wall, out=out, records=records,
                         table=table)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    atomic_write_bytes(out / "timing.json", (json.dumps(
        {"wall_s": wall, "points": len(points), "already_done": already, "ran": ran, "batch_size": size,
         "tasks": len(tasks), "workers": ex.workers, "executor": ex.description,
         "point_cpu_s": sum(r["timing"]["cpu_s"] for r in records.values()),
         "load_average_1min_at_end": load}, indent=2, sort_keys=True) + "\n").encode())
    _log(f"done in {wall:.1f} s: ran {ran}, skipped {already}; wrote {out / 'results.csv'}", progress)
    return report
