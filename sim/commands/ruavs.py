"""``tuav ruavs``: emulate the mission's rUAVs' battery telemetry over MAVLink (sim/standins/ruav_emulator.py)."""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
from pathlib import Path

from companion.core.errors import UserError
from companion.core.mission import load_mission
from companion.signing import add_signing_argument, load_signing_key


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mission", required=True, metavar="YAML", help="mission config (rUAV cells, system ids, battery)")
    p.add_argument("--vehicle", required=True, metavar="URL",
                   help="link to the charger's autopilot, read for LOCAL_POSITION_NED and vehicle time "
                        "(a mock vehicle link, or a SITL's second port), e.g. udpin:127.0.0.1:14541")
    p.add_argument("--link", required=True, metavar="URL",
                   help="where the rUAVs' telemetry goes (the companion's --ruav-link), e.g. udpout:127.0.0.1:14600")
    p.add_argument("--speedup", type=float, default=1.0,
                   help="vehicle time / wall time of the vehicle (the clock is always the vehicle's own; this only "
                        "scales wall-clock waits)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--seed", type=int, default=None,
                   help="draw the initial batteries as the simulator does (U(init_range_wh), numpy Generator); "
                        "default 0")
    g.add_argument("--batteries", default=None, metavar="WH,WH,...",
                   help="initial battery of each rUAV in Wh, config order")
    p.add_argument("--position-rate-hz", type=float, default=25.0,
                   help="LOCAL_POSITION_NED rate to ask the vehicle for (vehicle time)")
    p.add_argument("--summary-json", default=None, metavar="FILE",
                   help="write the final summary (flying times, harvested energy, counters) here")
    p.add_argument("--max-wall-s", type=float, default=None, help="stop after this many wall seconds")
    p.add_argument("--lockstep", action="store_true",
                   help="answer the vehicle's TIMESYNC ticks (tuav mock-vehicle --lockstep); "
                        "read --link only at a tick")
    add_signing_argument(p)


def parse_batteries(text: str, mission) -> list[float]:
    try:
        vals = [float(x) for x in text.split(",")]
    except ValueError:
        raise UserError(f"--batteries: expected {mission.n_ruavs} numbers separated by commas, got {text!r}") from None
    b = mission.battery
    if len(vals) != mission.n_ruavs:
        raise UserError(f"--batteries: expected {mission.n_ruavs} values (one per rUAV), got {len(vals)}")
    for v in vals:
        if not math.isfinite(v) or not (b.reserve_wh <= v <= b.capacity_wh):
            raise UserError(f"--batteries: {v} is outside [reserve {b.reserve_wh}, capacity {b.capacity_wh}] Wh")
    return vals


def run(args: argparse.Namespace) -> int:
    from sim.standins.ruav_emulator import EmulatorConfig, RuavEmulator, initial_batteries_from_seed

    mission = load_mission(args.mission)
    if not (args.speedup > 0 and math.isfinite(args.speedup)):
        raise UserError(f"--speedup: expected a positive number, got {args.speedup}")
    if not (0 < args.position_rate_hz <= 1000):
        raise UserError(f"--position-rate-hz: expected a rate in (0, 1000], got {args.position_rate_hz}")
    if args.batteries is not None:
        batteries = parse_batteries(args.batteries, mission)
    else:
        batteries = list(initial_batteries_from_seed(mission, 0 if args.seed is None else args.seed)[0])
    key = load_signing_key(args.signing_key_file)
    cfg = EmulatorConfig(vehicle_url=args.vehicle, link_url=args.link, speedup=args.speedup,
                         position_rate_hz=args.position_rate_hz, signing_key=key, max_wall_s=args.max_wall_s,
                         lockstep=args.lockstep)
    try:
        emu = RuavEmulator(mission, batteries, cfg)
    except (OSError, ValueError) as e:
        raise UserError(f"cannot open a link ({args.vehicle} / {args.link}): {e}") from None

    def _stop(signum, _frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _stop)
    emu.say(f"{mission.n_ruavs} rUAVs (system ids {list(mission.deployment.ruav_system_ids)}), batteries "
             f"{[round(x, 3) for x in batteries]} Wh, signing {'on' if key is not None else 'off'}")
    interrupted = False
    try:
        summary = emu.run()
    except KeyboardInterrupt:
        interrupted = True
        summary = emu.summary()
    finally:
        emu.close()
    summary["interrupted"] = interrupted
    text = json.dumps(summary, sort_keys=True)
    if args.summary_json:
        p = Path(args.summary_json)
        tmp = p.with_suffix(p.suffix + ".tmp")
        tmp.write_text(text + "\n")
        tmp.replace(p)
    print(text, file=sys.stdout, flush=True)
    return 130 if interrupted else 0
