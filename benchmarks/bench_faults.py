"""``make faults`` / ``make bench`` (faults): issue 4's fault runs on the shipped scenario-1 mission,
full-length episodes, written as a table to results/faults.md (the runs and checks: sim/fault_runs.py).

Every run goes at the demo's automatic speed-up (100x for seed 0, ~50 s each) except the blackout:
at 20x (~250 s) with the companion's and the mock's wall-clock floors lowered to 0.05 s (1 vehicle
s), so that the 1.5 s heartbeat failsafe and PX4's 1 s COM_OF_LOSS_T are timed in vehicle time, as
on a vehicle. (At 50x with 0.01 s floors the same run passed too, but the companion's own ~20 ms
scheduling pauses then tripped PX4's fallback a dozen times over the mission: measured.)
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from sim.demo import DEFAULT_MISSION
from sim.fault_runs import SEED, fault_runs, write_markdown

ROOT = Path(__file__).resolve().parents[1]
OUT_MD = ROOT / "results" / "faults.md"

BLACKOUT = {"speedup": 20.0, "wall_floor_s": 0.05}
BLACKOUT_AT_S, OVERRIDE_AT_S, ATTACK_FROM_S = 600.0, 1200.0, 300.0  # vehicle seconds into the mission


def run() -> dict:
    rows = fault_runs(DEFAULT_MISSION, seed=SEED, speedup=None, blackout_at_s=BLACKOUT_AT_S,
                      override_at_s=OVERRIDE_AT_S, attack_from_s=ATTACK_FROM_S, per_run={"blackout": BLACKOUT})
    header = {"when": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
              "mission": f"{DEFAULT_MISSION.stem} (shipped, full-length episode)", "flavour": "px4", "seed": SEED,
              "speedup": "the demo's automatic one; blackout run at 20x with 0.05 s wall floors"}
    write_markdown(rows, OUT_MD, header)
    return {r["name"]: {"ok": r["ok"], "detail": r["detail"], "wall_s": r["out"]["run"].get("bench_wall_s"),
                        "speedup": r["out"]["run"]["speedup"]}
            for r in rows} | {"all_ok": all(r["ok"] for r in rows), "table": str(OUT_MD.relative_to(ROOT))}


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
