"""``tuav plot-flight``: one flight's picture from its flight log and .tlog (sim/e2e/flight_picture.py)."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log_dir", metavar="LOG_DIR",
                   help="a companion's flight log directory, or a tuav demo's --log-dir (with companion/ in it)")
    p.add_argument("--out", metavar="PNG", default=None, help="where the picture goes (default LOG_DIR/flight.png)")
    p.add_argument("--mission", metavar="YAML", default=None,
                   help="the mission flown, for the grid and tuav simulate (default mission_configs/<the flight "
                        "log's mission>.yaml)")
    p.add_argument("--policy", metavar="NPZ", default=None,
                   help="the policy tuav simulate flies (default the one the flight log names)")


def run(args: argparse.Namespace) -> int:
    from sim.e2e.flight_picture import plot_flight

    print(plot_flight(args.log_dir, args.out, args.mission, args.policy), flush=True)
    return 0
