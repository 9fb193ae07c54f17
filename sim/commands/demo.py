"""``tuav demo``: one mission end to end on loopback beside the offline simulation (sim/e2e/demo.py)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from companion.core.errors import UserError
from companion.signing import add_signing_argument


def add_arguments(p: argparse.ArgumentParser) -> None:
    from sim.e2e.demo import DEFAULT_MISSION

    p.add_argument("--mission", default=str(DEFAULT_MISSION), metavar="YAML",
                   help="mission config (default mission_configs/scenario-1.yaml)")
    p.add_argument("--flavour", choices=("px4", "ardupilot"), default="px4", help="mock autopilot flavour")
    p.add_argument("--seed", type=int, default=0, help="initial batteries and start cell (the evaluator's draw)")
    p.add_argument("--free-running", action="store_true",
                   help="run the vehicle at a fixed --speedup instead of in lockstep (the default: vehicle time "
                        "advances only when the rUAV emulator and the companion have handled each tick, so a seed "
                        "gives the same flight log, byte for byte, at any machine load)")
    p.add_argument("--speedup", type=float, default=None,
                   help="with --free-running: vehicle time / wall time (default: 100, raised up to 120 for a long "
                        "episode so the demo stays under a minute)")
    p.add_argument("--policy", default=None, metavar="NPZ",
                   help="policy file (default: the mission's shipped policy under policies/)")
    p.add_argument("--faults", default=None, metavar="SPEC",
                   help="fault injection, by the mock vehicle: e.g. loss=0.1,latency_ms=50,blackout=600:3,"
                        "override=1200; with --autopilot-sitl, link faults only (loss, latency_ms, dup, reorder, "
                        "garbage, blackout) by tuav fault-proxy on the companion's link")
    p.add_argument("--log-dir", default=None, metavar="DIR", help="where the three processes log (default: a temp dir)")
    p.add_argument("--timeout", type=float, default=None,
                   help="wall seconds before the run is abandoned (default: the longest possible episode at "
                        "this speed-up, plus a margin)")
    p.add_argument("--json", action="store_true", help="print one JSON object {e2e, sim, run} on stdout")
    p.add_argument("-v", "--verbose", action="store_true", help="show every line the three processes log")
    p.add_argument("--intruder", action="store_true",
                   help="fault run: an unsigned intruder on the companion's autopilot link tries to move the vehicle "
                        "(use with --signing-key-file: everything it sends must be dropped)")
    p.add_argument("--autopilot-sitl", choices=("px4", "ardupilot"), default=None,
                   help="fly a real autopilot instead of the mock: PX4 SIH or ArduCopter SITL from ../shared/sitl "
                        "(or TUAV_SITL_DIR), in its own network namespace (needs root); default speed-up 5")
    p.add_argument("--sitl-param", action="append", default=None, metavar="NAME=VALUE",
                   help="with --autopilot-sitl: set this autopilot parameter (and read it back) before the flight, "
                        "e.g. COM_OBL_RC_ACT=5; repeatable")
    p.add_argument("--batteries", default=None, metavar="WH,WH,...",
                   help="initial rUAV batteries instead of the seed's draw (e.g. 26,24,28: a short episode)")
    add_signing_argument(p)


def _fmt(x, nd=2) -> str:
    return "-" if x is None else f"{x:.{nd}f}"


def format_summary(out: dict) -> str:
    """Events first, then the comparison table last, so a terminal shows the result at the bottom."""
    e2e, sim, run = out["e2e"], out["sim"], out["run"]
    lines = ["events (vehicle time):"]
    pauses = [ev for ev in e2e["events"] if ev.get("event") == "setpoint_stream_paused"]
    for ev in e2e["events"]:
        if ev.get("source") == "ruavs" or ev.get("event") == "failsafe_params":
            continue  # (the full failsafe listing is in --json; each difference has its own line)
        t = ev.get("t_vehicle_s")
        if ev.get("event") == "setpoint_stream_paused":
            # One line for them all, at the first: each is this machine not scheduling the companion
            # for a moment (over the wall floor) at a high speed-up, and a busy laptop logs dozens.
            # The flight log and --json keep every one.
            if ev is pauses[0]:
                longest = max(p.get("pause_s") or 0.0 for p in pauses)
                lines.append(f"  t={_fmt(t, 1)} s companion: setpoint_stream_paused x{len(pauses)} from here on "
                             f"(longest {_fmt(longest, 1)} vehicle s: the process was not scheduled; each is in "
                             "the flight log and in --json)")
            continue
        lines.append(f"  t={_fmt(t, 1)} s {ev.get('source')}: "
                     + ", ".join(f"{k}={v}" for k, v in ev.items() if k not in ("source", "t_vehicle_s")))
    target = f"{run['flavour']} SITL" if run.get("autopilot_sitl") else run["flavour"]
    pace = "lockstep" if run.get("lockstep") else f"speedup {run['speedup']:g}"
    lines += [(f"mission {run['mission']} ({target}, seed {run['seed']}, {pace}), "
               f"batteries {[round(b, 2) for b in run['battery_wh']]} Wh, start cell {run['start_cell']}"),
              f"{'rUAV':>5} {'e2e min':>9} {'sim min':>9} {'diff':>7}"]
    for i, (a, b) in enumerate(zip(e2e["flying_time_min"], sim["flying_time_min"])):
        d = None if a is None else a - b
        lines.append(f"{i:>5} {_fmt(a):>9} {_fmt(b):>9} {_fmt(d):>7}")
    lines.append(f"harvested: e2e {_fmt(e2e['harvested_wh'], 3)} Wh, sim {_fmt(sim['harvested_wh'], 3)} Wh")
    lines.append(f"completed: {e2e['completed']}, wall {run['wall_s']:.1f} s, logs {run['log_dir']}")
    return "\n".join(lines)


def parse_sitl_params(args: argparse.Namespace) -> dict[str, float] | None:
    if not args.sitl_param:
        return None
    if args.autopilot_sitl is None:
        raise UserError("--sitl-param: only with --autopilot-sitl")
    out: dict[str, float] = {}
    for item in args.sitl_param:
        name, sep, value = item.partition("=")
        try:
            number = float(value)
        except ValueError:
            number = None
        if not sep or not name or len(name) > 16 or not name.replace("_", "").isalnum() or number is None:
            raise UserError(f"--sitl-param {item!r}: expected NAME=VALUE, e.g. COM_OBL_RC_ACT=5")
        out[name.upper()] = number
    return out


def run(args: argparse.Namespace) -> int:
    from sim.e2e.demo import DemoOptions, run_demo

    if args.faults:
        from sim.standins.faults import parse_faults

        parse_faults(args.faults)  # a bad SPEC is the user's error, reported before anything starts
    batteries = None
    if args.batteries:
        try:
            batteries = [float(x) for x in args.batteries.split(",")]
        except ValueError:
            raise UserError(f"--batteries: expected comma-separated Wh values, got {args.batteries!r}") from None
    opt = DemoOptions(mission_path=Path(args.mission), flavour=args.flavour, sitl_params=parse_sitl_params(args),
                      autopilot_sitl=args.autopilot_sitl, batteries_wh=batteries, seed=args.seed, speedup=args.speedup,
                      faults=args.faults, signing_key_file=args.signing_key_file,
                      policy_path=Path(args.policy) if args.policy else None,
                      log_dir=Path(args.log_dir) if args.log_dir else None, timeout_s=args.timeout,
                      verbose=args.verbose, injector="unsigned" if args.intruder else None,
                      lockstep=not args.free_running)
    out = run_demo(opt)
    if args.json:
        print(json.dumps(out, sort_keys=True), flush=True)
    else:
        print(format_summary(out), flush=True)
    ok = out["e2e"]["completed"] or (args.faults and "override" in args.faults)
    if not out["e2e"]["completed"]:
        print("tuav demo: the end-to-end mission did not complete", file=sys.stderr)
    return 0 if ok else 1
