"""Sweeps (sim.experiments.sweeps): the reproduce sweep on 1 and on 2 local workers (alternating, best of two), the
per-point overhead of the local pool and of a local Ray instance (2 CPUs, in its own network
namespace: Ray binds every interface), and a 2,200-point tabular sweep on both.

Per-point overhead: 1,000 near-empty points (1 training episode, 2 evaluation episodes) through
the executor and the point store, one point per task and batched; the wall time per point in
steady state (from the first task's return to the last's, so pool or Ray start-up is excluded),
times the workers, minus the point's own compute time (measured in-process), is what the
executor costs per point of worker time.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "mission_configs" / "scenario-1.yaml"
N_TINY = 1000


def _load() -> float:
    return round(os.getloadavg()[0], 2)


def _spec(tmp: Path, name: str, body: str) -> list:
    from sim.experiments.sweeps.spec import expand, load_spec

    p = tmp / f"{name}.yaml"
    p.write_text(f"missions: {{s1: {MISSION}}}\n{body}")
    return expand(load_spec(p))


def _timed_sweep(points, out: Path, **kw) -> tuple[float, object]:
    from sim.experiments.sweeps.runner import run_sweep

    t0 = time.perf_counter()
    rep = run_sweep(points, out, progress=False, **kw)
    return time.perf_counter() - t0, rep


def _reproduce(tmp: Path, workers: int, run: int) -> dict:
    from sim.experiments.reproduce import run_reproduction

    load0 = _load()
    t0 = time.perf_counter()
    res = run_reproduction(tmp / f"reproduce-{workers}-{run}", workers=workers, progress=False)
    wall = time.perf_counter() - t0
    t = res["timing"]
    cpu = t["train_job_cpu_s"] + t["baseline_job_cpu_s"]
    return {"wall_s": round(wall, 2), "points": t["points"], "max_points_per_task": t["batch_size"],
            "point_cpu_s": round(cpu, 2),
            # points running at once (sum of point wall times / sweep wall): ~workers if the pool keeps them busy
            "concurrency": round((t["train_job_wall_s"] + t["baseline_job_wall_s"]) / t["jobs_s"], 2),
            # share of `workers` cores the points got: < 1 when other processes compete for the cores
            "cpu_share_of_workers": round(cpu / (t["jobs_s"] * workers), 2),
            "load_average_1min_before_after": [load0, _load()]}


def _overhead(tmp: Path, tag: str, compute_ms: float, executor) -> dict:
    """Steady-state wall time per point (first task's return -> last one's, so start-up is excluded),
    stores included; times the workers, minus the point's own compute: the executor's cost per point."""
    from sim.experiments.sweeps import batching
    from sim.experiments.sweeps.store import PointStore

    pts = _spec(tmp, "tiny", f"learners: [paper]\nseeds: {{start: 0, count: {N_TINY}}}\n"
                             "training: {episodes: 1}\nevaluation: {episodes: 2, seed: 0}\n")
    out = {}
    for label, size in (("one_point_per_task", 1), ("batched", None)):
        store = PointStore(tmp / f"{tag}-{label}").open()
        tasks = batching.batches(pts, executor.workers, size)
        t0 = time.perf_counter()
        first = last = None
        after_first = 0
        for records in executor.run([[p.config for p in t] for t in tasks]):
            for r in records:
                store.write(r)
            last = time.perf_counter()
            if first is None:
                first = last
            else:
                after_first += len(records)
        per_point_ms = 1e3 * (last - first) / after_first
        out[label] = {"points": len(pts), "tasks": len(tasks), "wall_s_with_start_up": round(last - t0, 3),
                      "wall_ms_per_point": round(per_point_ms, 3),
                      "overhead_ms_per_point": round(per_point_ms * executor.workers - compute_ms, 3)}
    return out


def _tabular(tmp: Path, tag: str, **kw) -> dict:
    pts = _spec(tmp, "tabular", "grid:\n  radio.pt_w: [10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0, 50.0, 55.0]\n"
                                "  radio.separation_m: [0.5, 1.0, 1.5, 2.0, 3.0]\nlearners: [paper, decay]\n"
                                "seeds: {start: 0, count: 20}\npolicies: [random, static, oracle, no-charge]\n"
                                "training: {episodes: 500}\nevaluation: {episodes: 500, seed: 0}\n")
    load0 = _load()
    wall, rep = _timed_sweep(pts, tmp / f"tabular-{tag}", **kw)
    rows = rep.table
    if not len(rows) == len(pts) == len({r["point"] for r in rows}):
        raise RuntimeError(f"tabular sweep: {len(rows)} rows for {len(pts)} points")
    cpu = sum(r["timing"]["cpu_s"] for r in rep.records.values())
    return {"points": len(pts), "wall_s": round(wall, 2), "points_per_s": round(len(pts) / wall, 1),
            "tasks": rep.tasks, "max_points_per_task": rep.batch_size, "point_cpu_s": round(cpu, 2),
            "load_average_1min_before_after": [load0, _load()]}


def run() -> dict:
    from sim.experiments.sweeps.point import run_point

    result: dict = {"cpu_count": os.cpu_count()}
    with tempfile.TemporaryDirectory(prefix="tuav-bench-sweep-") as d:
        tmp = Path(d)
        # Alternating runs, best of two each: the other engineers' load on the shared cores comes and goes.
        runs = {1: [], 2: []}
        for i in range(2):
            for w in (1, 2):
                runs[w].append(_reproduce(tmp, w, i))
        best = {w: min(r, key=lambda x: x["wall_s"]) for w, r in runs.items()}
        result["reproduce"] = {"workers_1_runs": runs[1], "workers_2_runs": runs[2],
                               "best_wall_s": {"workers_1": best[1]["wall_s"], "workers_2": best[2]["wall_s"]},
                               "speedup_2_vs_1": round(best[1]["wall_s"] / best[2]["wall_s"], 2), "goal_speedup": 1.8}

        tiny = _spec(tmp, "tiny-c", "learners: [paper]\nseeds: {start: 0, count: 50}\ntraining: {episodes: 1}\n"
                                    "evaluation: {episodes: 2, seed: 0}\n")
        run_point(tiny[0].config)  # compile/load the kernels first
        t0 = time.perf_counter()
        for p in tiny:
            run_point(p.config)
        compute_ms = 1e3 * (time.perf_counter() - t0) / len(tiny)
        from sim.experiments.sweeps.executors import LocalExecutor

        with LocalExecutor(2) as ex:
            result["per_point"] = {"compute_ms_in_process": round(compute_ms, 3),
                                   "local_2_workers": _overhead(tmp, "local", compute_ms, ex)}
        result["tabular_sweep"] = {"local_2_workers": _tabular(tmp, "local", workers=2)}

        # Ray's servers bind every interface: the Ray instance runs in its own network namespace (only lo).
        ray_json = tmp / "ray.json"
        subprocess.run(["unshare", "-n", "--", "sh", "-c", 'ip link set lo up && exec "$0" "$@"', sys.executable,
                        "-m", "benchmarks.bench_sweep", "ray", str(tmp), str(compute_ms), str(ray_json)],
                       cwd=ROOT, check=True, timeout=900)
        ray_part = json.loads(ray_json.read_text())
        result["ray_start_s"] = ray_part["ray_start_s"]
        result["per_point"]["ray_2_cpus"] = ray_part["per_point"]
        result["tabular_sweep"]["ray_2_cpus"] = ray_part["tabular_sweep"]
    result["load_average_1min_at_end"] = _load()
    return result


def _ray_part(tmp: Path, compute_ms: float) -> dict:
    """The Ray measurements, in this process (run inside a network namespace by ``run``)."""
    import ray

    from sim.experiments.sweeps.executors import RayExecutor

    t0 = time.perf_counter()
    ray.init(num_cpus=2, _node_ip_address="127.0.0.1", include_dashboard=False, object_store_memory=200 * 2**20,
             log_to_driver=False)
    try:
        out = {"ray_start_s": round(time.perf_counter() - t0, 2)}
        with RayExecutor(None) as ex:
            out["per_point"] = _overhead(tmp, "ray", compute_ms, ex)
        out["tabular_sweep"] = _tabular(tmp, "ray", use_ray=True)
    finally:
        ray.shutdown()
    return out


if __name__ == "__main__" and sys.argv[1:2] == ["ray"]:
    _tmp, _compute_ms, _out = Path(sys.argv[2]), float(sys.argv[3]), Path(sys.argv[4])
    _out.write_text(json.dumps(_ray_part(_tmp, _compute_ms)))
