"""``tuav simulate``: one episode offline from given initial conditions (the reference step)."""

from __future__ import annotations

import argparse
import json
import sys

from companion.core import grid
from companion.core.errors import UserError
from companion.core.mission import load_mission
from sim.model.episode import POLICY_NAMES, simulate_episode


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mission", required=True, help="mission YAML (e.g. mission_configs/scenario-1.yaml)")
    p.add_argument("--policy", required=True,
                   help=f"a policy file (.npz, greedy over available actions) or one of: {', '.join(POLICY_NAMES)}")
    p.add_argument("--batteries", required=True,
                   help="initial battery of each rUAV in Wh, comma-separated, config order (e.g. 80,70,90)")
    p.add_argument("--start-cell", required=True, action="append",
                   help="charger's start cell as row,col (ignored by 'static', which starts in the centre); "
                        "a fleet mission takes it once per charger, in charger order")
    p.add_argument("--seed", type=int, default=0, help="seed of the 'random' policy (default 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument("--out", metavar="FILE", help="also write the JSON object (every charger's path) to FILE")
    p.add_argument("--episode-key", type=int, default=0,
                   help="fleet missions: the episode's own stream (rUAV random walks), default 0")


def _floats(text: str, what: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",")]
    except ValueError:
        raise UserError(f"{what}: expected comma-separated numbers, got {text!r}") from None


def _cell(text: str) -> tuple[int, int]:
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        return int(parts[0]), int(parts[1])
    except ValueError:
        raise UserError(f"--start-cell: expected row,col (two integers), got {text!r}") from None


def format_table(result: dict, cols: int) -> str:
    n = len(result["battery_wh"])
    head = f"{'t_s':>7} {'action':>6} {'cell':>6} " + " ".join(f"{'B' + str(i) + '_wh':>8}" for i in range(n))
    head += f" {'harv_wh':>9} {'reward':>9}  left"
    lines = [
        f"mission {result['mission']}, policy {result['policy']}, seed {result['seed']}",
        f"start cell {tuple(result['start_cell'])}" + ("  (--start-cell ignored: static starts in the centre cell)"
                                                       if result["start_cell_ignored"] else ""),
        f"initial batteries (Wh): {', '.join(f'{b:.2f}' for b in result['battery_wh'])}",
        "",
        head,
    ]
    for st in result["steps"]:
        r, c = grid.cell_rowcol(st["cell"], cols)
        left = ",".join(str(i) for i in st["left"])
        lines.append(f"{st['t_s']:7.0f} {grid.ACTION_NAMES[st['action']]:>6} {f'({r},{c})':>6} "
                     + " ".join(f"{b:8.3f}" for b in st["battery_wh"])
                     + f" {sum(st['harvested_wh']):9.5f} {st['reward']:9.3f}  {left}")
    lines += [
        "",
        f"steps: {result['n_steps']}, harvested {result['harvested_wh_total']:.4f} Wh, return {result['return']:.3f}",
        "flying time (min): " + ", ".join(f"rUAV {i} {t:.3f}" for i, t in enumerate(result["flying_time_min"]))
        + f"; mean {result['mean_flying_time_min']:.3f}",
    ]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    mission = load_mission(args.mission)
    if not mission.is_paper_shaped:
        return _run_fleet(args, mission)
    if len(args.start_cell) != 1:
        raise UserError(f"--start-cell: mission {mission.source} has one charger, got {len(args.start_cell)} cells")
    result = simulate_episode(mission, args.policy, _floats(args.batteries, "--batteries"),
                              _cell(args.start_cell[0]), seed=args.seed)
    _write_out(args, result)
    if args.json:
        json.dump(result, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(format_table(result, mission.grid.cols))
        if result["start_cell_ignored"]:
            print("note: --start-cell ignored: the static policy starts in the centre cell", file=sys.stderr)
    return 0


def _write_out(args: argparse.Namespace, result: dict) -> None:
    if args.out:
        from pathlib import Path

        out = Path(args.out)
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            tmp = out.with_name(out.name + ".tmp")
            tmp.write_text(json.dumps(result) + "\n")
            tmp.replace(out)
        except OSError as e:
            raise UserError(f"--out: cannot write {out}: {e}") from None


def _run_fleet(args: argparse.Namespace, mission) -> int:
    """A fleet (or moving-rUAV) mission: the fleet engine, every charger's path."""
    from sim.model.fleet_episode import format_fleet_table, simulate_fleet_episode

    if args.episode_key < 0:
        raise UserError(f"--episode-key: expected a non-negative integer, got {args.episode_key}")
    result = simulate_fleet_episode(mission, args.policy, _floats(args.batteries, "--batteries"),
                                    [_cell(c) for c in args.start_cell], seed=args.seed, key=args.episode_key)
    _write_out(args, result)
    if args.json:
        json.dump(result, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(format_fleet_table(result))
    return 0
