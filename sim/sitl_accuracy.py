"""End to end on the real autopilots vs the offline model (``make sitl-accuracy``).

Short scenario-1, -2 and -3 missions (5 battery sets each, episodes of 1-4 min) flown by
``tuav demo --autopilot-sitl`` on ArduCopter SITL and PX4 SIH, each compared with ``tuav simulate``
from the same batteries and start cell: every rUAV's flying time within 0.25 min, the total harvest
within 10 % on ArduCopter (the plain model) and within 5 % on PX4 of the hover-error model (the
mission with PX4 SIH's measured ``hover_error`` block, ``mission_configs/scenario-1-px4-sih.yaml``;
docs/model.md, "Hover error"). The table goes to results/sitl_accuracy.md.

    python -m sim.sitl_accuracy [--autopilot px4|ardupilot] [--scenario N] [--sets K] [--out FILE]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

from companion.errors import UserError
from companion.mission import load_mission

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "mission_configs"
# PX4 SIH's hover error, measured with `tuav hover-error` on calibration flights (not these ones).
PX4_HOVER_MISSION = MISSIONS / "scenario-1-px4-sih.yaml"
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
HARVEST_TOL = {"ardupilot": 0.10, "px4": 0.05}
# What the harvest is compared with: the plain model on ArduCopter, the hover-error model on PX4.
REFERENCE = {"ardupilot": "plain", "px4": "hover-error"}


@dataclass(frozen=True)
class Flight:
    autopilot: str
    scenario: int
    batteries: tuple[float, ...]


def flights(autopilots=AUTOPILOTS, scenarios=SCENARIOS, sets: int = len(BATTERY_SETS)) -> list[Flight]:
    return [Flight(a, s, BATTERY_SETS[k]) for a in autopilots for s in scenarios for k in range(sets)]


def hover_error_block() -> dict:
    """PX4 SIH's ``hover_error`` mapping, as shipped in its scenario-1 variant."""
    data = yaml.safe_load(PX4_HOVER_MISSION.read_text(encoding="utf-8"))
    return data["hover_error"]


def mission_path(autopilot: str, scenario: int, work_dir: Path) -> Path:
    """The mission flown: the shipped scenario, on PX4 with the hover-error block added (same policy)."""
    base = MISSIONS / f"scenario-{scenario}.yaml"
    if REFERENCE[autopilot] == "plain":
        return base
    data = yaml.safe_load(base.read_text(encoding="utf-8"))
    data["hover_error"] = hover_error_block()
    p = Path(work_dir) / f"scenario-{scenario}-{autopilot}.yaml"
    p.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return p


def fly(f: Flight, log_dir: Path) -> dict:
    """One flight and its comparison: a row of the table."""
    from sim.demo import DemoOptions, run_demo
    from sim.episode import simulate_episode

    log_dir.mkdir(parents=True, exist_ok=True)
    mpath = mission_path(f.autopilot, f.scenario, log_dir)
    out = run_demo(DemoOptions(mission_path=mpath, autopilot_sitl=f.autopilot, speedup=SPEEDUP[f.autopilot],
                               batteries_wh=list(f.batteries), log_dir=log_dir / "demo"),
                   say=lambda _text: None)
    e2e, sim, run = out["e2e"], out["sim"], out["run"]
    plain = simulate_episode(load_mission(MISSIONS / f"scenario-{f.scenario}.yaml"), run["policy"],
                             run["battery_wh"], tuple(run["start_cell"]))
    ft_diff = [None if a is None else a - b
               for a, b in zip(e2e["flying_time_min"], sim["flying_time_min"], strict=True)]
    harvest = e2e["harvested_wh"]
    gap = None if harvest is None else harvest / sim["harvested_wh"] - 1.0
    gap_plain = None if harvest is None else harvest / plain["harvested_wh_total"] - 1.0
    ok = (bool(e2e["completed"]) and all(d is not None and abs(d) <= FLYING_TOL_MIN for d in ft_diff)
          and gap is not None and abs(gap) <= HARVEST_TOL[f.autopilot])
    return {
        "scenario": f"scenario-{f.scenario}", "autopilot": f.autopilot, "batteries": list(f.batteries),
        "reference": REFERENCE[f.autopilot], "completed": bool(e2e["completed"]), "passed": ok,
        "flying_time_e2e_min": e2e["flying_time_min"], "flying_time_sim_min": sim["flying_time_min"],
        "flying_time_diff_min": ft_diff,
        "harvest_e2e_wh": harvest, "harvest_reference_wh": sim["harvested_wh"],
        "harvest_plain_wh": plain["harvested_wh_total"], "harvest_gap": gap, "harvest_gap_plain": gap_plain,
        "speedup": SPEEDUP[f.autopilot], "wall_s": run["wall_s"], "log_dir": str(log_dir),
    }


def _signed(x, nd: int = 3, pct: bool = False) -> str:
    if x is None:
        return "-"
    return f"{100 * x:+.1f} %" if pct else f"{x:+.{nd}f}"


def format_table(rows: list[dict], when: str, total_wall_s: float) -> str:
    n_pass = sum(r["passed"] for r in rows)
    hover = hover_error_block()
    lines = [
        "# End to end on the real autopilots vs the offline model",
        "",
        f"`make sitl-accuracy` ({when}): `tuav demo --autopilot-sitl` with each scenario's shipped policy, short "
        "episodes (initial batteries 21-23.5 Wh), compared with `tuav simulate` from the same batteries and start "
        f"cell. Limits: every rUAV within {FLYING_TOL_MIN} min; harvest within "
        f"{HARVEST_TOL['ardupilot']:.0%} of the plain model on ArduCopter SITL, within {HARVEST_TOL['px4']:.0%} of "
        "the hover-error model on PX4 SIH (the mission plus PX4 SIH's measured `hover_error`: horizontal RMS "
        f"{hover['horizontal_rms_m']} m, vertical mean {hover['vertical_mean_m']} m, sd {hover['vertical_sd_m']} m; "
        "docs/model.md, \"Hover error\"). The model's flying times are the reference's.",
        "",
        f"{n_pass} of {len(rows)} flights pass; {total_wall_s / 60:.1f} min of wall time "
        f"({total_wall_s / max(1, len(rows)):.0f} s a flight, SITL start-up included).",
        "",
        "| mission | autopilot | speed-up | batteries Wh | outcome | flying time e2e - sim (min) | harvest e2e Wh "
        "| model Wh | e2e / model - 1 | plain model Wh | e2e / plain - 1 | wall s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        outcome = "PASS" if r["passed"] else ("FAIL" if r["completed"] else "FAIL (not completed)")
        e2e = "-" if r["harvest_e2e_wh"] is None else f"{r['harvest_e2e_wh']:.4f}"
        lines.append(
            f"| {r['scenario']} | {r['autopilot']} | {r['speedup']:g} | {'/'.join(f'{b:g}' for b in r['batteries'])} "
            f"| {outcome} | {', '.join(_signed(d) for d in r['flying_time_diff_min'])} | {e2e} "
            f"| {r['harvest_reference_wh']:.4f} ({r['reference']}) | {_signed(r['harvest_gap'], pct=True)} "
            f"| {r['harvest_plain_wh']:.4f} | {_signed(r['harvest_gap_plain'], pct=True)} | {r['wall_s']:.0f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim.sitl_accuracy", description=__doc__.splitlines()[0])
    p.add_argument("--autopilot", choices=AUTOPILOTS, action="append", help="default: both")
    p.add_argument("--scenario", type=int, choices=SCENARIOS, action="append", help="default: 1, 2 and 3")
    p.add_argument("--sets", type=int, default=len(BATTERY_SETS), choices=range(1, len(BATTERY_SETS) + 1),
                   help=f"battery sets per scenario (default {len(BATTERY_SETS)})")
    p.add_argument("--out", default=str(ROOT / "results" / "sitl_accuracy.md"), help="the table (Markdown)")
    p.add_argument("--log-dir", default=None, help="keep every flight's logs here (default: a temp dir)")
    args = p.parse_args(argv)
    from sim.standins.sitl import missing_reason

    todo = flights(args.autopilot or AUTOPILOTS, args.scenario or SCENARIOS, args.sets)
    for a in sorted({f.autopilot for f in todo}):
        why = missing_reason(a)
        if why is not None:
            print(f"sitl-accuracy: {a}: did not run: {why}", file=sys.stderr)
            return 2
    base = Path(args.log_dir) if args.log_dir else Path(tempfile.mkdtemp(prefix="tuav-sitl-accuracy-"))
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    rows = []
    wall0 = time.monotonic()
    try:
        for k, f in enumerate(todo):
            row = fly(f, base / f"{k:02d}-{f.autopilot}-scenario-{f.scenario}")
            rows.append(row)
            print(f"[{k + 1}/{len(todo)}] {row['scenario']} {row['autopilot']} {row['batteries']}: "
                  f"{'PASS' if row['passed'] else 'FAIL'}, harvest {_signed(row['harvest_gap'], pct=True)} "
                  f"({row['reference']}), flying time {', '.join(_signed(d) for d in row['flying_time_diff_min'])} "
                  f"min, {row['wall_s']:.0f} s", file=sys.stderr, flush=True)
    except UserError as e:
        print(f"sitl-accuracy: error: {e}", file=sys.stderr)
        return 2
    finally:
        if rows:
            Path(args.out).write_text(format_table(rows, when, time.monotonic() - wall0), encoding="utf-8")
            print(f"sitl-accuracy: table in {args.out}, logs in {base}", file=sys.stderr)
    return 0 if all(r["passed"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
