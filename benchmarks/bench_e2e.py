"""``make bench`` (e2e): one ``tuav demo --free-running`` per flavour at the demo's automatic
speed-up, one more on the longest episode among the first 40 seeds, and one ``tuav demo`` in
lockstep (the demo's default: its wall time).

Figures: the companion's decision latency (latest battery report received -> setpoint sent, from
the ``latency_us`` of every decision in its flight log; p50 / p99), the setpoint rate the mock
vehicle received while the companion was in control (Hz of vehicle time, from the mock's
counter over the in-control window), the demo's wall time and how close it came to the
offline simulation.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from sim.e2e.demo import DEFAULT_MISSION, DemoOptions, run_demo

SPEEDUP = None  # the demo's own choice (sim.e2e.demo.auto_speedup): 100 for seed 0
SEED = 0
LONGEST_SEED = 6  # scenario-1's longest episode among seeds 0-39 (102.5 min): the demo picks 120x


def _decision_latencies_us(log_dir: Path) -> list[float]:
    out = []
    path = log_dir / "companion" / "flight_log.jsonl"
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if rec.get("type") == "decision" and rec.get("latency_us") is not None:
            out.append(float(rec["latency_us"]))
    return out


def _setpoint_rate_hz(out: dict) -> float | None:
    """Setpoints the mock counted / vehicle seconds from OFFBOARD/GUIDED entry to the landing command."""
    ev = out["e2e"]["events"]
    t_in = next((e["t_vehicle_s"] for e in ev if e.get("event") == "in_control"), None)
    t_end = next((e["t_vehicle_s"] for e in ev if e.get("event") in ("mission_over",)), None)
    log = Path(out["run"]["log_dir"]) / "mock-events.jsonl"
    stop = None
    for line in log.read_text(encoding="utf-8").splitlines():
        rec = json.loads(line)
        if rec.get("event") == "stop":
            stop = rec
    if stop is None or t_in is None or t_end is None or t_end <= t_in:
        return None
    # Setpoints before OFFBOARD (the PX4 pre-stream) and during the landing are a few seconds' worth;
    # counting them over the in-control window overstates the rate by well under 1 %.
    return stop["vehicle"]["setpoints"] / (t_end - t_in)


def one(flavour: str, seed: int = SEED, lockstep: bool = False) -> dict:
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="tuav-bench-e2e-") as tmp:
        # free-running at SPEEDUP: this measures latency and setpoint rate under a wall-clock deadline
        # (a lockstep run has neither: its vehicle waits for the companion); lockstep: the demo's
        # default, for its wall time (its latencies, from the summary, are the code path's)
        opt = DemoOptions(mission_path=DEFAULT_MISSION, flavour=flavour, seed=seed, speedup=SPEEDUP,
                          log_dir=Path(tmp) / "run", lockstep=lockstep)
        out = run_demo(opt)
        comp = json.loads((Path(opt.log_dir) / "companion" / "summary.json").read_text(encoding="utf-8"))
        lat = _decision_latencies_us(Path(opt.log_dir))
        rate = _setpoint_rate_hz(out)
    e2e, sim = out["e2e"], out["sim"]
    ft_diff = [None if a is None else round(a - b, 4) for a, b in zip(e2e["flying_time_min"], sim["flying_time_min"])]
    return {
        "completed": e2e["completed"],
        "seed": seed,
        "wall_s": out["run"]["wall_s"],
        "lockstep": lockstep,
        "speedup": None if lockstep else out["run"]["speedup"],
        "decision_latency_us_p50": (round(float(np.percentile(lat, 50)), 1) if lat
                                    else comp["decision_latency_us"]["p50"]),
        "decision_latency_us_p99": (round(float(np.percentile(lat, 99)), 1) if lat
                                    else comp["decision_latency_us"]["p99"]),
        "decisions": len(lat) or comp["decision_latency_us"]["n"],
        "setpoint_rate_hz_vehicle": None if rate is None else round(rate, 2),
        "companion_setpoint_rate_hz_vehicle": comp.get("setpoint_rate_hz_vehicle"),
        "companion_max_setpoint_gap_vehicle_s": comp.get("max_setpoint_gap_vehicle_s"),
        # the machine is shared: a busy one explains slow streams and long latency tails
        "load_avg_1min_before_after": [round(load_before, 2), round(os.getloadavg()[0], 2)],
        "flying_time_diff_min": ft_diff,
        "harvested_wh_e2e": e2e["harvested_wh"],
        "harvested_wh_sim": sim["harvested_wh"],
    }


def run() -> dict:
    return {"mission": DEFAULT_MISSION.stem, "seed": SEED, "px4": one("px4"), "ardupilot": one("ardupilot"),
            "px4_longest_seed": one("px4", LONGEST_SEED), "px4_lockstep": one("px4", lockstep=True)}


ACCURACY_RUNS = ([("scenario-1", flavour, seed) for flavour in ("px4", "ardupilot") for seed in range(5)]
                 + [(name, "px4", seed) for name in ("scenario-2", "scenario-3") for seed in range(5)])


def accuracy(runs=ACCURACY_RUNS, speedup: float | None = SPEEDUP) -> list[dict]:
    """Full-length episodes (the tests use shorter ones): e2e vs offline for each (mission, flavour, seed)."""
    rows = []
    for name, flavour, seed in runs:
        with tempfile.TemporaryDirectory(prefix="tuav-e2e-acc-") as tmp:
            out = run_demo(DemoOptions(mission_path=DEFAULT_MISSION.with_name(f"{name}.yaml"), flavour=flavour,
                                       seed=seed, speedup=speedup, log_dir=Path(tmp) / "run"))
        e2e, sim = out["e2e"], out["sim"]
        d = [None if a is None else a - b for a, b in zip(e2e["flying_time_min"], sim["flying_time_min"])]
        rel = None if not e2e["harvested_wh"] else e2e["harvested_wh"] / sim["harvested_wh"] - 1.0
        ok = (e2e["completed"] and all(x is not None and abs(x) <= 0.25 for x in d)
              and rel is not None and abs(rel) <= 0.10)
        rows.append({"mission": name, "flavour": flavour, "seed": seed, "ok": ok, "diff_min": d, "harvest_rel": rel,
                     "e2e": e2e["flying_time_min"], "sim": sim["flying_time_min"],
                     "completed": e2e["completed"], "wall_s": out["run"]["wall_s"],
                     "speedup": out["run"]["speedup"]})
    return rows


def _signed(x: float | None, nd: int = 3) -> str:
    return "-" if x is None else f"{x:+.{nd}f}"


def write_accuracy(rows: list[dict], path: Path) -> None:
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    intro = (f"`python -m benchmarks.bench_e2e --accuracy` ({when}): `tuav demo` with each mission's shipped "
             "policy at the demo's automatic speed-up, each seed's initial batteries and start cell; limits "
             "0.25 min per rUAV and 10 % of the total harvest.")
    lines = ["# End to end vs offline, full-length episodes", "", intro, "",
             ("| mission | flavour | seed | outcome | flying time e2e - sim (min) | harvest e2e/sim - 1 | completed "
              "| speed-up | wall s |"),
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        rel = "-" if r["harvest_rel"] is None else f"{100 * r['harvest_rel']:+.2f} %"
        diffs = ", ".join(_signed(x) for x in r["diff_min"])
        lines.append(f"| {r['mission']} | {r['flavour']} | {r['seed']} | {'PASS' if r['ok'] else 'FAIL'} | {diffs} | "
                     f"{rel} | {r['completed']} | {r['speedup']:g} | {r['wall_s']:.1f} |")
    lines.append("")
    path.write_text("\n".join(lines), encoding="utf-8")


if __name__ == "__main__":
    import sys

    if "--accuracy" in sys.argv:
        rows = accuracy()
        write_accuracy(rows, Path(__file__).resolve().parents[1] / "results" / "e2e_accuracy.md")
        print(json.dumps(rows, indent=2))
    else:
        print(json.dumps(run(), indent=2))
