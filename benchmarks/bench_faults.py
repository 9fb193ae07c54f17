"""``make faults`` / ``make bench`` (faults): the fault runs, written as tables to results/faults.md.

Three targets:

- the mock vehicle (sim/e2e/fault_runs.py): the shipped scenario-1 mission, full-length episode, seed 0,
  in lockstep (``tuav demo``'s default): clean, 10 % loss + 50 ms, a 3 s blackout, a pilot override,
  signing against an unsigned intruder;
- ArduCopter SITL and PX4 SIH (sim/e2e/sitl_fault_runs.py), where ``../shared/sitl`` is present: short
  scenario-1 episodes at 4x, 10 % loss + 50 ms and a 3 s blackout through the fault proxy, and the
  companion killed and restarted mid-mission. Where a SITL cannot run, its section says why (never
  a pass).

``python -m benchmarks.bench_faults [mock] [ardupilot] [px4]`` runs only the targets named.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

from sim.e2e.demo import DEFAULT_MISSION
from sim.e2e.fault_runs import SEED, fault_runs, write_markdown

ROOT = Path(__file__).resolve().parents[1]
OUT_MD = ROOT / "results" / "faults.md"

BLACKOUT_AT_S, OVERRIDE_AT_S, ATTACK_FROM_S = 600.0, 1200.0, 300.0  # vehicle seconds into the mission
TARGETS = ("mock", "ardupilot", "px4")
SITL_TITLES = {"ardupilot": "ArduCopter SITL", "px4": "PX4 SIH"}


def _mock_section() -> tuple[str, str, list[dict]]:
    rows = fault_runs(DEFAULT_MISSION, seed=SEED, speedup=None, blackout_at_s=BLACKOUT_AT_S,
                      override_at_s=OVERRIDE_AT_S, attack_from_s=ATTACK_FROM_S)
    intro = (f"`tuav demo --flavour px4 --seed {SEED} [--faults SPEC]` (lockstep), mission "
             f"`{DEFAULT_MISSION.stem}` (shipped, full-length episode); the mock injects the faults itself. "
             "Times are the mock's vehicle seconds.")
    return "Mock vehicle (PX4 flavour)", intro, rows


def _sitl_section(autopilot: str) -> tuple[str, str, list[dict]]:
    from sim.e2e import sitl_fault_runs as s
    from sim.standins.sitl import missing_reason

    title = SITL_TITLES[autopilot]
    why = missing_reason(autopilot)
    if why is not None:
        return title, f"**Did not run** (not passed): {why}.", []
    with tempfile.TemporaryDirectory(prefix=f"tuav-faults-{autopilot}-") as tmp:
        rows = s.sitl_fault_runs(autopilot, Path(tmp))
    params = ("`--sitl-param COM_OBL_RC_ACT=5 --sitl-param COM_OF_LOSS_T=1` (the SITL's rcS sets COM_OF_LOSS_T "
              "to 1 s x the speed factor)" if autopilot == "px4" else "stock parameters (FS_GCS_ENABLE 0)")
    intro = (f"`tuav demo --autopilot-sitl {autopilot} --speedup {s.SPEEDUP:g} --batteries "
             f"{','.join(f'{b:g}' for b in s.BATTERIES_WH)} --faults SPEC` (the companion's link through "
             f"`tuav fault-proxy`), and for the restart the emulator and two companions started by hand "
             f"(sim/e2e/sitl_fault_runs.py); {params}. Short scenario-1 episodes (2.4 min). Times are the "
             "autopilot's vehicle seconds (its `time_boot_ms`).")
    return title, intro, rows


def run(targets: tuple[str, ...] = TARGETS) -> dict:
    sections = []
    for t in targets:
        t0 = time.monotonic()
        sections.append(_mock_section() if t == "mock" else _sitl_section(t))
        print(f"== faults {t}: {time.monotonic() - t0:.0f} s wall", flush=True)
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    preface = (f"`make faults` ({when}; `python -m benchmarks.bench_faults`), one run each; the pass criteria are "
               "in sim/e2e/fault_runs.py (mock) and sim/e2e/sitl_fault_runs.py (SITLs).")
    write_markdown(sections, OUT_MD, preface)
    out: dict = {"table": str(OUT_MD.relative_to(ROOT)), "when": when}
    for (title, _, rows), t in zip(sections, targets, strict=True):
        out[t] = {r["name"]: {"ok": r["ok"], "detail": r["detail"], "wall_s": r["out"]["run"].get("bench_wall_s")}
                  for r in rows} or {"ran": False, "title": title}
    out["all_ok"] = all(r["ok"] for _, _, rows in sections for r in rows) and all(rows for _, _, rows in sections)
    return out


if __name__ == "__main__":
    chosen = tuple(a for a in sys.argv[1:] if a in TARGETS) or TARGETS
    result = run(chosen)
    print(json.dumps(result, indent=2))
    sys.exit(0 if result["all_ok"] else 1)
