"""Training speed: env steps/s of the numba training kernel (compile excluded), seconds of one
paper-protocol training, the batch evaluator's episodes/s, and whole-command wall times of
``tuav train`` (a fresh process each: import + cached-kernel load + training + writing the file)."""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "mission_configs" / "scenario-1.yaml"


def _tuav_train(out: Path, protocol: str) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "sim.cli", "train", "--mission", str(SCENARIO), "--protocol", protocol,
                    "--no-progress", "--out", str(out)], check=True, cwd=ROOT, capture_output=True)
    return time.perf_counter() - t0


def run() -> dict:
    from companion.core.mission import load_mission
    from sim.evaluate.charger import evaluate, sample_conditions
    from sim.learn import qlearning as train

    mission = load_mission(SCENARIO)
    train.train(mission, "paper", episodes=50)  # compile (or load the on-disk cache) first
    out: dict = {}
    for proto in train.PROTOCOLS:
        runs = [train.train(mission, proto, seed=s) for s in range(3)]
        secs = [r.seconds for r in runs]
        out[f"{proto}_protocol_train_s"] = round(float(np.median(secs)), 3)
        out[f"{proto}_protocol_steps"] = int(runs[0].steps)
        out[f"{proto}_steps_per_s"] = round(float(np.median([r.steps / r.seconds for r in runs])), 0)
    out["kernel_steps_per_s"] = out["paper_steps_per_s"]

    q = train.train(mission, "paper", seed=0).q
    cond = sample_conditions(mission, 20_000, 0)
    evaluate(mission, q, sample_conditions(mission, 10, 1))  # compile
    t0 = time.perf_counter()
    evaluate(mission, q, cond)
    out["evaluate_greedy_episodes_per_s"] = round(cond.n_episodes / (time.perf_counter() - t0), 0)

    with tempfile.TemporaryDirectory() as d:
        for proto in train.PROTOCOLS:
            walls = [_tuav_train(Path(d) / f"{proto}.npz", proto) for _ in range(2)]
            out[f"tuav_train_{proto}_wall_s"] = round(min(walls), 2)
    return out


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
