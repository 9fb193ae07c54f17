"""Whole ``tuav reproduce`` run (default: 5 seeds, 50,000 episodes, 10,000 evaluation episodes)
into a temporary folder: wall time of the command and the run's own timing.json."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run() -> dict:
    with tempfile.TemporaryDirectory(prefix="tuav-bench-reproduce-") as tmp:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "sim.cli", "reproduce", "--out", tmp, "--quiet"],
                       check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        timing = json.loads((Path(tmp) / "timing.json").read_text())
    cpu = timing["train_job_cpu_s"] + timing["baseline_job_cpu_s"]
    job_wall = timing["train_job_wall_s"] + timing["baseline_job_wall_s"]
    return {
        "command_wall_s": round(wall, 2),
        "jobs_wall_s": round(timing["jobs_s"], 2),
        "job_cpu_s": round(cpu, 2),
        "workers": timing["workers"],
        "job_wall_sum_s": round(job_wall, 2),
        "parallel_speedup": round(job_wall / timing["jobs_s"], 2),  # sum of job wall times / pool wall time
        # what the pool would take with both cores to itself: job CPU time / workers
        "idle_estimate_jobs_s": round(cpu / timing["workers"], 2),
        "load_average_1min_at_end": timing["load_average_1min_at_end"],
        "training_steps": timing["training_steps"],
        "budget_s": 120,
    }
