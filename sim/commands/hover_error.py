"""``tuav hover-error LOG ...``: a mission's ``hover_error`` and ``transit`` blocks measured from
companion flight logs (docs/model.md, "Hover error" and "Transit")."""

from __future__ import annotations

import argparse

from sim.e2e.hover_error_log import (
    DEFAULT_SETTLE_S,
    format_block,
    format_transit_block,
    hover_error_figures,
    measure,
    measure_hops,
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("logs", nargs="+", metavar="LOG",
                   help="companion log directories (flight_log.jsonl + flight.tlog), pooled")
    p.add_argument("--mission", required=True, metavar="YAML",
                   help="the mission flown (its separation, cell size and step, for the transit block)")
    p.add_argument("--settle-s", type=float, default=DEFAULT_SETTLE_S,
                   help=f"vehicle seconds after a setpoint change not counted as hover (default {DEFAULT_SETTLE_S:g}: "
                        "the hop to the next cell and its settling, which the transit block counts)")
    p.add_argument("--label", default=None,
                   help="the blocks' measured_on text (default: the command line)")


def run(args: argparse.Namespace) -> int:
    from companion.core.mission import HoverError, load_mission
    from sim.model.hover_power import overhead_factor

    mission = load_mission(args.mission)
    off = measure(args.logs, args.settle_s)
    label = args.label if args.label is not None else f"tuav hover-error --settle-s {args.settle_s:g} " + " ".join(
        args.logs)
    print(format_block(off, label), end="")
    overhead = overhead_factor(HoverError(**hover_error_figures(off)), mission.radio.separation_m)
    print(format_transit_block(measure_hops(args.logs, mission, overhead), label), end="")
    return 0
