"""``tuav hover-error LOG ...``: a mission's ``hover_error`` block measured from companion flight logs."""

from __future__ import annotations

import argparse

from sim.hover_error_log import DEFAULT_SETTLE_S, format_block, measure


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("logs", nargs="+", metavar="LOG",
                   help="companion log directories (flight_log.jsonl + flight.tlog), pooled")
    p.add_argument("--settle-s", type=float, default=DEFAULT_SETTLE_S,
                   help=f"vehicle seconds after a setpoint change not counted as hover (default {DEFAULT_SETTLE_S:g}: "
                        "the hop to the next cell and its overshoot)")
    p.add_argument("--label", default=None,
                   help="the block's measured_on text (default: the log directories)")


def run(args: argparse.Namespace) -> int:
    off = measure(args.logs, args.settle_s)
    label = args.label if args.label is not None else f"tuav hover-error --settle-s {args.settle_s:g} " + " ".join(
        args.logs)
    print(format_block(off, label), end="")
    return 0
