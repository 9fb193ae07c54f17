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
    return {
        "command_wall_s": round(wall, 2),
        "jobs_wall_s": round(timing["jobs_s"], 2),
        "job_cpu_s": round(cpu, 2),
        "workers": timing["workers"],
        "parallel_speedup": round(cpu / timing["jobs_s"], 2),  # job CPU time / job wall time
        "training_steps": timing["training_steps"],
        "budget_s": 120,
    }
