"""``make faults`` / ``make bench`` (faults): issue 4's fault runs, written as a table to results/faults.md
(the runs and checks: sim/fault_runs.py). Short episodes of scenario-1 (see ``short_mission``) keep the
five runs at a few minutes; the blackout run goes at speed-up 10 (see ``BLACKOUT_SPEEDUP``)."""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import yaml

from sim.demo import DEFAULT_MISSION
from sim.fault_runs import SEED, fault_runs, write_markdown

ROOT = Path(__file__).resolve().parents[1]
OUT_MD = ROOT / "results" / "faults.md"


INIT_RANGE_WH = (22.0, 32.0)  # short episodes (3-14 min), same policy fingerprint as scenario-1
SPEEDUP_SHORT = 25.0


def short_mission(directory: Path) -> Path:
    """scenario-1 with a narrower initial battery range: the policy applies, the runs take ~30 s each."""
    data = yaml.safe_load(DEFAULT_MISSION.read_text(encoding="utf-8"))
    data["battery"]["init_range_wh"] = list(INIT_RANGE_WH)
    p = directory / "scenario-1-short.yaml"
    p.write_text(yaml.safe_dump(data), encoding="utf-8")
    return p


def run() -> dict:
    with tempfile.TemporaryDirectory(prefix="tuav-faults-mission-") as tmp:
        mission = short_mission(Path(tmp))
        rows = fault_runs(mission, seed=SEED, speedup=SPEEDUP_SHORT, blackout_at_s=60.0, override_at_s=120.0,
                          attack_from_s=40.0)
    header = {"when": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
              "mission": f"scenario-1 with init_range_wh {list(INIT_RANGE_WH)}", "flavour": "px4", "seed": SEED,
              "speedup": SPEEDUP_SHORT}
    write_markdown(rows, OUT_MD, header)
    return {r["name"]: {"ok": r["ok"], "detail": r["detail"], "wall_s": r["out"]["run"].get("bench_wall_s")}
            for r in rows} | {"all_ok": all(r["ok"] for r in rows), "table": str(OUT_MD.relative_to(ROOT))}


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
