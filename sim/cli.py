"""``tuav``: the command line. A thin layer: parse, call one function, print.

Each subcommand lives in its own module (imported only when chosen, so ``tuav companion`` never
loads the training stack). A ``UserError`` becomes a one-line message and exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from companion.core.errors import UserError

# name -> (module with add_arguments/run, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "train": ("sim.commands.train", "train a Q-table policy for a mission"),
    "simulate": ("sim.commands.simulate", "run one episode offline from given initial conditions"),
    "evaluate": ("sim.commands.evaluate", "compare policies on common random numbers"),
    "reproduce": ("sim.commands.reproduce", "regenerate the paper's figures and the results table"),
    "sweep": ("sim.commands.sweep", "train and evaluate every point of a sweep spec, locally or on a Ray cluster"),
    "fleet-reproduce": ("sim.commands.fleet_reproduce", "the fleet table and figures (beyond the paper)"),
    "mock-vehicle": ("sim.commands.mock_vehicle", "run the MAVLink mock multicopter (PX4 or ArduPilot flavour)"),
    "fault-proxy": ("sim.commands.fault_proxy", "apply link faults (loss, latency, blackout, ...) between a companion "
                    "and an autopilot"),
    "ruavs": ("sim.commands.ruavs", "emulate the mission's rUAVs' MAVLink battery telemetry"),
    "companion": ("companion.cli", "fly a trained policy through a MAVLink autopilot"),
    "preflight": ("companion.preflight_cli", "every check the companion runs before it arms, without arming: "
                  "one PASS/WARN/FAIL line each"),
    "hover-error": ("sim.commands.hover_error", "measure the charger's hover error from companion flight logs "
                                                "(a mission's hover_error block)"),
    "plot-flight": ("sim.commands.plot_flight", "draw one flight from its flight log and .tlog: the charger's "
                    "track, the rUAVs' batteries and the harvest beside tuav simulate's"),
    "plan": ("sim.commands.plan", "write a mission's grid, fence and rally point as a QGroundControl .plan"),
    "demo": ("sim.commands.demo", "end-to-end demo: mock vehicle + rUAV emulator + companion on loopback"),
}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = argparse.ArgumentParser(
        prog="tuav",
        description="Q-learning trajectories for a charger drone (tUAV) recharging hotspot drones (rUAVs).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    chosen = None
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if argv and argv[0] == name:
            chosen = importlib.import_module(module_name)
            chosen.add_arguments(p)
    args = parser.parse_args(argv)
    try:
        return int(chosen.run(args) or 0)
    except UserError as e:
        print(f"tuav {args.command}: error: {e}", file=sys.stderr)
        return UserError.exit_code
    except KeyboardInterrupt:
        print(f"tuav {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
