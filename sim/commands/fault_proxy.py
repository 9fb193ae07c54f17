"""``tuav fault-proxy``: the mission link's faults between a companion and a real autopilot
(sim/standins/fault_proxy.py)."""

from __future__ import annotations

import argparse
import math
import signal

from companion.core.errors import UserError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--autopilot", required=True, metavar="URL",
                   help="the autopilot's companion port: udpin:127.0.0.1:14540 (PX4 sends there) or "
                        "tcp:127.0.0.1:5760 (ArduPilot SITL)")
    p.add_argument("--companion", required=True, metavar="URL",
                   help="the companion's side, e.g. udpout:127.0.0.1:14640 (the companion runs "
                        "--autopilot udpin:127.0.0.1:14640)")
    p.add_argument("--speedup", type=float, default=1.0,
                   help="the autopilot's speed-up (vehicle s per wall s), to run its clock on between two "
                        "timestamps")
    p.add_argument("--faults", required=True, metavar="SPEC",
                   help="link faults, as tuav mock-vehicle --faults: loss, latency_ms, dup, reorder, garbage, "
                        "blackout (vehicle seconds of the autopilot's clock)")
    p.add_argument("--events", default=None, metavar="FILE",
                   help="append JSON-lines events (start, blackout start/end, stop with counters) here")
    p.add_argument("--seed", type=int, default=0, help="seed of the faults' random draws")
    p.add_argument("--max-wall-s", type=float, default=None, help="stop after this many wall seconds")


def run(args: argparse.Namespace) -> int:
    from sim.standins.fault_proxy import Endpoint, FaultProxy, check_link_faults_only
    from sim.standins.faults import parse_faults

    if not (math.isfinite(args.speedup) and 0 < args.speedup <= 1000):
        raise UserError(f"--speedup: expected a number in (0, 1000], got {args.speedup}")
    if args.max_wall_s is not None and not args.max_wall_s > 0:
        raise UserError(f"--max-wall-s: expected a positive number, got {args.max_wall_s}")
    spec = parse_faults(args.faults)
    check_link_faults_only(spec)
    autopilot = Endpoint(args.autopilot, "--autopilot")
    try:
        companion = Endpoint(args.companion, "--companion")
    except UserError:
        autopilot.close()
        raise
    proxy = FaultProxy(autopilot, companion, spec, speedup=args.speedup, seed=args.seed, events_path=args.events)
    stop = {"now": False}

    def on_signal(_signum, _frame):
        stop["now"] = True

    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, on_signal)
    try:
        proxy.run(lambda: stop["now"], args.max_wall_s)
    finally:
        proxy.close()
    return 0
