"""End to end on the real autopilots vs the offline model (``make sitl-accuracy``).

Short scenario-1, -2 and -3 missions (5 battery sets each, episodes of 1-4 min) flown by
``tuav demo --autopilot-sitl`` on ArduCopter SITL and PX4 SIH, each compared with ``tuav simulate``
from the same batteries and start cell, twice: the plain model, and the autopilot's model (the
scenario plus the autopilot's measured ``hover_error`` and ``transit`` blocks, from
``mission_configs/scenario-1-px4-sih.yaml`` and ``scenario-1-arducopter-sitl.yaml``; docs/model.md,
"Hover error" and "Transit"). A flight passes with every rUAV's flying time within 0.25 min and its
harvest within 10 % of the autopilot's model; a scenario passes on an autopilot when its five flights
pass and their total harvest is within 10 % (ArduCopter) or 5 % (PX4) of the model's total. (Single
PX4 SIH flights scatter: one diagonal hop between cells costs 3.6 s of harvest on average with an sd
of 1.7 s, from hop to hop; so a single flight is judged at 10 %, and the model by the five.) The table goes to
results/sitl_accuracy.md; each flight's ``tuav demo --json`` object is kept beside its logs (with
the flight's picture, ``demo/flight.png``, that ``tuav demo`` draws against the autopilot's model), and
``--recompare DIR`` rebuilds the table from them against the current models (no flying).

    python -m sim.e2e.sitl_accuracy [--autopilot px4|ardupilot] [--scenario N] [--sets K] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

from companion.core.errors import UserError
from companion.core.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = ROOT / "mission_configs"
# Each autopilot's measured blocks, from `tuav hover-error` on calibration flights (not these ones).
MODEL_MISSION = {"ardupilot": MISSIONS / "scenario-1-arducopter-sitl.yaml",
                 "px4": MISSIONS / "scenario-1-px4-sih.yaml"}
MODEL_BLOCKS = ("hover_error", "transit")
AUTOPILOTS = ("ardupilot", "px4")
SCENARIOS = (1, 2, 3)
# The autopilots' own speed-ups (../shared/sitl/README.md: ArduCopter reaches 10x on 2 cores, PX4
# SIH ~4.8x at 5): what the SITL suite flies too.
SPEEDUP = {"ardupilot": 10.0, "px4": 5.0}
# Initial batteries (Wh) a little above the 20 Wh reserve: episodes of 1-4 min.
BATTERY_SETS = (
    (22.5, 21.5, 23.5),
    (23.0, 22.0, 22.5),
    (21.5, 23.5, 22.0),
    (22.0, 22.5, 23.0),
    (23.5, 21.0, 22.5),
)
FLYING_TOL_MIN = 0.25
HARVEST_TOL = {"ardupilot": 0.10, "px4": 0.05}  # a scenario's five flights together against the model's total
FLIGHT_HARVEST_TOL = 0.10  # one flight against the model (PX4 SIH's hops scatter: see the docstring)
NAME = {"ardupilot": "ArduCopter SITL", "px4": "PX4 SIH"}


@dataclass(frozen=True)
class Flight:
    autopilot: str
    scenario: int
    batteries: tuple[float, ...]


def flights(autopilots=AUTOPILOTS, scenarios=SCENARIOS, sets: int = len(BATTERY_SETS)) -> list[Flight]:
    return [Flight(a, s, BATTERY_SETS[k]) for a in autopilots for s in scenarios for k in range(sets)]


def model_blocks(autopilot: str) -> dict:
    """The autopilot's measured ``hover_error`` / ``transit`` mappings, as shipped in its scenario-1 variant."""
    data = yaml.safe_load(MODEL_MISSION[autopilot].read_text(encoding="utf-8"))
    return {k: data[k] for k in MODEL_BLOCKS if k in data}


def model_mission_path(autopilot: str, scenario: int, work_dir: Path) -> Path:
    """The scenario with the autopilot's blocks added (same name and fingerprint: the shipped policy flies it)."""
    data = yaml.safe_load((MISSIONS / f"scenario-{scenario}.yaml").read_text(encoding="utf-8"))
    data.update(model_blocks(autopilot))
    p = Path(work_dir) / f"scenario-{scenario}-{autopilot}.yaml"
    p.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return p


def fly(f: Flight, log_dir: Path) -> dict:
    """One flight (the autopilot's model mission: the companion and the emulator ignore its blocks) and
    its comparison: a row of the table. The demo's --json object goes to ``log_dir/demo.json``."""
    from sim.e2e.demo import DemoOptions, run_demo

    log_dir.mkdir(parents=True, exist_ok=True)
    mpath = model_mission_path(f.autopilot, f.scenario, log_dir)
    out = run_demo(DemoOptions(mission_path=mpath, autopilot_sitl=f.autopilot, speedup=SPEEDUP[f.autopilot],
                               batteries_wh=list(f.batteries), log_dir=log_dir / "demo"),
                   say=lambda _text: None)
    (log_dir / "demo.json").write_text(json.dumps({"flight": [f.autopilot, f.scenario, list(f.batteries)],
                                                   "demo": out}, default=str), encoding="utf-8")
    return compare(f, out, log_dir)


def compare(f: Flight, out: dict, log_dir: Path) -> dict:
    """A flight's ``tuav demo --json`` object against ``tuav simulate`` (plain and the autopilot's model)
    from the same batteries and start cell."""
    from sim.model.episode import simulate_episode

    e2e, run = out["e2e"], out["run"]
    start = tuple(run["start_cell"])
    plain = simulate_episode(load_mission(MISSIONS / f"scenario-{f.scenario}.yaml"), run["policy"],
                             run["battery_wh"], start)
    model = simulate_episode(load_mission(model_mission_path(f.autopilot, f.scenario, log_dir)), run["policy"],
                             run["battery_wh"], start)
    ft_diff = [None if a is None else a - b
               for a, b in zip(e2e["flying_time_min"], model["flying_time_min"], strict=True)]
    harvest = e2e["harvested_wh"]
    gap = None if harvest is None else harvest / model["harvested_wh_total"] - 1.0
    gap_plain = None if harvest is None else harvest / plain["harvested_wh_total"] - 1.0
    ok = (bool(e2e["completed"]) and all(d is not None and abs(d) <= FLYING_TOL_MIN for d in ft_diff)
          and gap is not None and abs(gap) <= FLIGHT_HARVEST_TOL)
    return {
        "scenario": f"scenario-{f.scenario}", "autopilot": f.autopilot, "batteries": list(f.batteries),
        "completed": bool(e2e["completed"]), "passed": ok,
        "flying_time_e2e_min": e2e["flying_time_min"], "flying_time_model_min": model["flying_time_min"],
        "flying_time_diff_min": ft_diff,
        "harvest_e2e_wh": harvest, "harvest_model_wh": model["harvested_wh_total"],
        "harvest_plain_wh": plain["harvested_wh_total"], "harvest_gap": gap, "harvest_gap_plain": gap_plain,
        "moves": sum(1 for st in model["steps"] if st["action"] != 4),
        "steps": len(model["steps"]),
        "speedup": run["speedup"], "wall_s": run["wall_s"], "log_dir": str(log_dir),
    }


def scenario_totals(rows: list[dict]) -> list[dict]:
    """Per autopilot and scenario: its flights' total harvest against the model's, and whether the
    scenario passes (every flight flown and passed, the total within HARVEST_TOL)."""
    out = []
    for a in AUTOPILOTS:
        for s in SCENARIOS:
            mine = [r for r in rows if r["autopilot"] == a and r["scenario"] == f"scenario-{s}"]
            if not mine:
                continue
            flown = [r for r in mine if "not_flown" not in r and r["harvest_e2e_wh"] is not None]
            e2e = sum(r["harvest_e2e_wh"] for r in flown)
            model = sum(r["harvest_model_wh"] for r in flown)
            gap = e2e / model - 1.0 if flown else None
            ok = (len(flown) == len(mine) and all(r["passed"] for r in mine) and gap is not None
                  and abs(gap) <= HARVEST_TOL[a])
            out.append({"autopilot": a, "scenario": f"scenario-{s}", "flights": len(mine),
                        "flights_passed": sum(bool(r["passed"]) for r in mine), "harvest_e2e_wh": e2e,
                        "harvest_model_wh": model, "harvest_gap": gap, "passed": ok})
    return out


def all_passed(rows: list[dict]) -> bool:
    return all(r["passed"] for r in rows) and all(t["passed"] for t in scenario_totals(rows))


def not_flown(f: Flight, log_dir: Path, why: str) -> dict:
    """A row for a flight whose SITL or demo did not start (an infrastructure failure, not a result)."""
    return {"scenario": f"scenario-{f.scenario}", "autopilot": f.autopilot, "batteries": list(f.batteries),
            "completed": False, "passed": False, "not_flown": why, "log_dir": str(log_dir)}


def recompare(bases: list[Path]) -> list[dict]:
    """Rows rebuilt from the ``demo.json`` files runs left under ``bases`` (no flying)."""
    rows = []
    for p in sorted(q for base in bases for q in Path(base).glob("*/demo.json")):
        rec = json.loads(p.read_text(encoding="utf-8"))
        a, s, b = rec["flight"]
        rows.append(compare(Flight(a, int(s), tuple(b)), rec["demo"], p.parent))
    if not rows:
        raise UserError(f"--recompare {' '.join(map(str, bases))}: no */demo.json under it (a sitl-accuracy run's "
                        "--log-dir)")
    return rows


def _signed(x, nd: int = 3, pct: bool = False) -> str:
    if x is None:
        return "-"
    return f"{100 * x:+.1f} %" if pct else f"{x:+.{nd}f}"


def _blocks_text(autopilot: str) -> str:
    b = model_blocks(autopilot)
    parts = []
    if "hover_error" in b:
        he = b["hover_error"]
        parts.append(f"hover error {he['horizontal_rms_m']} m RMS horizontal, vertical {he['vertical_mean_m']:+} m "
                     f"mean / {he['vertical_sd_m']} m sd")
    if "transit" in b:
        tr = b["transit"]
        parts.append(f"transit lost/kept {tr['orthogonal_lost_s']}/{tr['orthogonal_kept_s']} s (orthogonal hop), "
                     f"{tr['diagonal_lost_s']}/{tr['diagonal_kept_s']} s (diagonal)")
    return "; ".join(parts) or "none"


def format_table(rows: list[dict], when: str, total_wall_s: float | None, note: str | None = None) -> str:
    lines = [
        "# End to end on the real autopilots vs the offline model",
        "",
        f"`make sitl-accuracy` ({when}): `tuav demo --autopilot-sitl` with each scenario's shipped policy, short "
        "episodes (initial batteries 21-23.5 Wh), compared with `tuav simulate` from the same batteries and start "
        "cell: the plain model, and the autopilot's model (the scenario plus the autopilot's measured blocks, "
        "docs/model.md \"Hover error\" and \"Transit\", measured on calibration flights that are not in this "
        f"table). A flight passes when it completes, every rUAV is within {FLYING_TOL_MIN} min of the autopilot's "
        f"model and its harvest within {FLIGHT_HARVEST_TOL:.0%} of it; a scenario passes on an autopilot when its "
        f"flights pass and their total harvest is within {HARVEST_TOL['ardupilot']:.0%} (ArduCopter) or "
        f"{HARVEST_TOL['px4']:.0%} (PX4) of the model's total. Single PX4 SIH flights scatter more than its model: "
        "a diagonal hop between cells costs 3.6 s of harvest on average, with an sd of 1.7 s from hop to hop.",
        "",
    ]
    if note:
        lines += [note, ""]
    flown = [r for r in rows if "not_flown" not in r]
    for a in AUTOPILOTS:
        mine = [r for r in flown if r["autopilot"] == a]
        if not mine:
            continue
        tol = HARVEST_TOL[a]
        n_model = sum(r["passed"] for r in mine)
        n_tol = sum(r["completed"] and r["harvest_gap"] is not None and abs(r["harvest_gap"]) <= tol for r in mine)
        n_plain = sum(r["completed"] and r["harvest_gap_plain"] is not None and abs(r["harvest_gap_plain"]) <= tol
                      for r in mine)
        gaps = [r["harvest_gap"] for r in mine if r["harvest_gap"] is not None]
        spread = f"{_signed(min(gaps), pct=True)} to {_signed(max(gaps), pct=True)}" if gaps else "-"
        lines.append(f"- {NAME[a]} ({mine[0]['speedup']:g}x; its model: {_blocks_text(a)}): {n_model} of {len(mine)} "
                     f"flights pass; single flights against the model {spread}, {n_tol} of {len(mine)} within "
                     f"{tol:.0%}; within {tol:.0%} of the plain model: {n_plain} of {len(mine)}.")
    for a in AUTOPILOTS:
        walls = [r["wall_s"] for r in flown if r["autopilot"] == a]
        if walls:
            lines.append(f"- Wall time, {NAME[a]}: {sum(walls) / 60:.1f} min for {len(walls)} flights "
                         f"({min(walls):.0f}-{max(walls):.0f} s a flight, SITL start-up and landing included).")
    if total_wall_s is not None:
        lines.append(f"- The whole run: {total_wall_s / 60:.1f} min.")
    for r in rows:
        if "not_flown" in r:
            lines.append(f"- Not flown: {r['scenario']} on {r['autopilot']}, batteries {r['batteries']}: "
                         f"{r['not_flown']}")
    totals = scenario_totals(rows)  # a scenario with an unflown flight shows as failed
    lines += ["", "Per scenario (its flights together):", "",
              "| mission | autopilot | flights passed | harvest e2e Wh | model Wh | e2e / model - 1 | tolerance "
              "| outcome |",
              "|---|---|---|---|---|---|---|---|"]
    for t in totals:
        lines.append(f"| {t['scenario']} | {t['autopilot']} | {t['flights_passed']} of {t['flights']} "
                     f"| {t['harvest_e2e_wh']:.4f} | {t['harvest_model_wh']:.4f} "
                     f"| {_signed(t['harvest_gap'], pct=True)} "
                     f"| {HARVEST_TOL[t['autopilot']]:.0%} | {'PASS' if t['passed'] else 'FAIL'} |")
    lines += [
        "",
        "Every flight:",
        "",
        "| mission | autopilot | batteries Wh | moves / steps | outcome | flying time e2e - model (min) "
        "| harvest e2e Wh | model Wh | e2e / model - 1 | plain Wh | e2e / plain - 1 | wall s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in flown:
        outcome = "PASS" if r["passed"] else ("FAIL" if r["completed"] else "FAIL (not completed)")
        e2e = "-" if r["harvest_e2e_wh"] is None else f"{r['harvest_e2e_wh']:.4f}"
        lines.append(
            f"| {r['scenario']} | {r['autopilot']} | {'/'.join(f'{b:g}' for b in r['batteries'])} "
            f"| {r['moves']} / {r['steps']} | {outcome} | {', '.join(_signed(d) for d in r['flying_time_diff_min'])} "
            f"| {e2e} | {r['harvest_model_wh']:.4f} | {_signed(r['harvest_gap'], pct=True)} "
            f"| {r['harvest_plain_wh']:.4f} | {_signed(r['harvest_gap_plain'], pct=True)} | {r['wall_s']:.0f} |")
    return "\n".join(lines) + "\n"


def _line(k: int, n: int, row: dict) -> str:
    if "not_flown" in row:
        return f"[{k}/{n}] {row['scenario']} {row['autopilot']} {row['batteries']}: not flown: {row['not_flown']}"
    return (f"[{k}/{n}] {row['scenario']} {row['autopilot']} {row['batteries']}: "
            f"{'PASS' if row['passed'] else 'FAIL'}, harvest {_signed(row['harvest_gap'], pct=True)} (model) "
            f"{_signed(row['harvest_gap_plain'], pct=True)} (plain), flying time "
            f"{', '.join(_signed(d) for d in row['flying_time_diff_min'])} min, {row['wall_s']:.0f} s")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim.e2e.sitl_accuracy", description=__doc__.splitlines()[0])
    p.add_argument("--autopilot", choices=AUTOPILOTS, action="append", help="default: both")
    p.add_argument("--scenario", type=int, choices=SCENARIOS, action="append", help="default: 1, 2 and 3")
    p.add_argument("--sets", type=int, default=len(BATTERY_SETS), choices=range(1, len(BATTERY_SETS) + 1),
                   help=f"battery sets per scenario (default {len(BATTERY_SETS)})")
    p.add_argument("--out", default=str(ROOT / "results" / "sitl_accuracy.md"), help="the table (Markdown)")
    p.add_argument("--log-dir", default=None, help="keep every flight's logs here (default: a temp dir)")
    p.add_argument("--recompare", nargs="+", default=None, metavar="DIR",
                   help="no flying: rebuild the table from runs' --log-dir against the current models")
    p.add_argument("--note", default=None,
                   help="a line for the table's introduction (e.g. where the flights came from)")
    args = p.parse_args(argv)
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    try:
        if args.recompare is not None:
            rows = recompare([Path(d) for d in args.recompare])
            Path(args.out).write_text(format_table(rows, f"recompared {when} from the flights' demo.json", None,
                                                   args.note), encoding="utf-8")
            for k, row in enumerate(rows):
                print(_line(k + 1, len(rows), row), file=sys.stderr)
            return 0 if all_passed(rows) else 1
        return _fly_all(args, when)
    except UserError as e:
        print(f"sitl-accuracy: error: {e}", file=sys.stderr)
        return 2


def _fly_all(args, when: str) -> int:
    from sim.standins.sitl import missing_reason

    todo = flights(args.autopilot or AUTOPILOTS, args.scenario or SCENARIOS, args.sets)
    for a in sorted({f.autopilot for f in todo}):
        why = missing_reason(a)
        if why is not None:
            print(f"sitl-accuracy: {a}: did not run: {why}", file=sys.stderr)
            return 2
    base = Path(args.log_dir) if args.log_dir else Path(tempfile.mkdtemp(prefix="tuav-sitl-accuracy-"))
    rows = []
    wall0 = time.monotonic()
    try:
        for k, f in enumerate(todo):
            log_dir = base / f"{k:02d}-{f.autopilot}-scenario-{f.scenario}"
            try:
                rows.append(fly(f, log_dir))
            except RuntimeError as e:  # the SITL did not start or get ready: say so, fly the rest
                rows.append(not_flown(f, log_dir, " ".join(str(e).split())[:300]))
            print(_line(k + 1, len(todo), rows[-1]), file=sys.stderr, flush=True)
    finally:
        if rows:
            Path(args.out).write_text(format_table(rows, when, time.monotonic() - wall0), encoding="utf-8")
            print(f"sitl-accuracy: table in {args.out}, logs in {base}", file=sys.stderr)
    return 0 if all_passed(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
