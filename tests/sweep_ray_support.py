"""Run by tests/test_sweep.py inside a fresh network namespace (``unshare -n``, only ``lo`` up): Ray's
servers bind every interface, so the local Ray instance (2 CPUs) lives where only loopback exists.

    python tests/sweep_ray_support.py SPEC OUT KILL_SPEC KILL_OUT REPORT.json

Sweeps SPEC into OUT on Ray; then sweeps KILL_SPEC into KILL_OUT one point per task and, once a
first point is stored, SIGKILLs a Ray worker while it runs a task. Writes what happened to REPORT.json;
the test checks the tables.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import threading
from pathlib import Path

from polling import WaitTimeout, wait_until

KILL_WITHIN_S = 120


def ray_task_pids() -> list[int]:
    """Ray worker processes executing our task (Ray titles them ray::run_batch while it runs)."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes()
            except OSError:
                continue
            if cmd.startswith(b"ray::run_batch"):
                pids.append(int(d.name))
    return pids


def main(spec: str, out: str, kill_spec: str, kill_out: str, report_path: str) -> int:
    import ray

    from sim.experiments.sweeps.runner import run_sweep
    from sim.experiments.sweeps.spec import expand, load_spec

    ray.init(num_cpus=2, _node_ip_address="127.0.0.1", include_dashboard=False, object_store_memory=100 * 2**20,
             log_to_driver=False)
    try:
        node_ips = sorted({n["NodeManagerAddress"] for n in ray.nodes()})
        rep = run_sweep(expand(load_spec(spec)), out, use_ray=True, progress=False)
        report = {"node_ips": node_ips, "workers": rep.workers, "executor": rep.executor, "ran": rep.ran}

        points = expand(load_spec(kill_spec))
        killed: list[int] = []

        def kill_a_worker() -> bool:
            if list((Path(kill_out) / "points").glob("*.npz")):
                for pid in ray_task_pids()[:1]:
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
            return bool(killed)

        def killer():
            with contextlib.suppress(WaitTimeout):  # the report's empty "killed" says it
                wait_until(kill_a_worker, KILL_WITHIN_S, "a Ray worker running a task after the first point was stored")

        t = threading.Thread(target=killer, daemon=True)
        t.start()
        rep = run_sweep(points, kill_out, use_ray=True, batch_size=1, progress=False)
        t.join(timeout=5)
        report.update({"killed": killed, "kill_points": len(points), "kill_ran": rep.ran})
    finally:
        ray.shutdown()
    Path(report_path).write_text(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:6]))
