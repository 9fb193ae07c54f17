"""``tuav evaluate``: compare policies (files or named baselines) on common random numbers, each with its
share of the occupancy bound (sim.evaluate.occupancy)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from companion.core.errors import UserError
from companion.core.mission import load_mission
from companion.core.policy_file import load_policy


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mission", required=True, metavar="YAML", help="mission config")
    p.add_argument("--policy", required=True, nargs="+", metavar="P",
                   help="policy files (.npz) and/or named policies: random, static, oracle, no-charge")
    p.add_argument("--episodes", type=int, default=10_000, help="evaluation episodes (default 10000)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the initial conditions and of the random policy (default 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")


def _label(spec: str, taken: dict) -> str:
    base = Path(spec).stem if spec.endswith(".npz") else spec
    label, k = base, 2
    while label in taken:
        label, k = f"{base}#{k}", k + 1
    return label


def run(args: argparse.Namespace) -> int:
    from sim.evaluate.charger import POLICY_NAMES, compare, sample_conditions

    mission = load_mission(args.mission)
    if args.seed < 0:
        raise UserError(f"--seed: expected a non-negative integer, got {args.seed}")
    if not mission.is_paper_shaped:
        return _run_fleet(args, mission)
    policies: dict[str, object] = {}
    for spec in args.policy:
        if spec in POLICY_NAMES:
            policies[_label(spec, policies)] = spec
        elif spec.endswith(".npz") or Path(spec).exists():
            policies[_label(spec, policies)] = load_policy(spec, mission).q
        else:
            raise UserError(f"--policy: {spec!r} is neither a policy file nor one of: {', '.join(POLICY_NAMES)}")
    cond = sample_conditions(mission, args.episodes, args.seed)
    result = compare(mission, policies, cond, seed=args.seed)
    for name, share in _one_charger_occupancy(mission, policies, args).items():
        result["policies"][name]["occupancy_share"] = share
    result["mission"] = mission.name
    result["policy_sources"] = dict(zip(policies, args.policy, strict=True))
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"{mission.name}: {result['n_episodes']} episodes on common random numbers (seed {args.seed}); "
          "episode mean flying time over the rUAVs")
    w = max(10, *(len(k) for k in policies))
    print(f"  {'policy':<{w}}  {'mean min':>9}  {'SE':>6}  {'harvested Wh':>12}  {'occupancy':>9}")
    for name, v in result["policies"].items():
        print(f"  {name:<{w}}  {v['mean_min']:9.3f}  {v['se_min']:6.3f}  {v['harvested_wh_mean']:12.3f}  "
              f"{100 * v['occupancy_share']:8.2f}%")
    if result["paired"]:
        print("paired differences (a - b), 'better' only beyond 3 paired SE:")
        for d in result["paired"]:
            z = "" if d["z"] is None else f"  z {d['z']:+7.1f}"
            print(f"  {d['a']:>{w}} - {d['b']:<{w}}  {d['mean_diff_min']:+8.4f} ± {d['se_min']:.4f} min{z}  "
                  f"{d['verdict']}")
    return 0


def _one_charger_occupancy(mission, policies: dict[str, object], args: argparse.Namespace) -> dict[str, float]:
    """Each policy's occupancy share (docs/fleets.md), from the fleet engine's recorded episodes: for one
    charger it flies the same episodes as sim.evaluate.charger (the oracle is most-battery-first)."""
    from sim.evaluate.fleet import evaluate_fleet, sample_fleet_conditions

    cond = sample_fleet_conditions(mission, args.episodes, args.seed)
    fleet_name = {"oracle": "most-battery-first"}
    return {name: evaluate_fleet(mission, fleet_name.get(p, p) if isinstance(p, str) else p, cond, args.seed,
                                 occupancy=True).occupancy_share for name, p in policies.items()}


def _run_fleet(args: argparse.Namespace, mission) -> int:
    """Fleets and moving rUAVs: the fleet baselines and policy files, every metric, paired."""
    from sim.evaluate.baselines import FLEET_POLICY_NAMES
    from sim.evaluate.fleet import METRICS, compare_fleet, sample_fleet_conditions
    from sim.evaluate.policies import load_fleet_policy

    policies: dict[str, object] = {}
    for spec in args.policy:
        if spec in FLEET_POLICY_NAMES:
            policies[_label(spec, policies)] = spec
        elif spec.endswith(".npz") or Path(spec).exists():
            policies[_label(spec, policies)] = load_fleet_policy(spec, mission)
        else:
            raise UserError(f"--policy: {spec!r} is neither a policy file nor one of: {', '.join(FLEET_POLICY_NAMES)}")
    cond = sample_fleet_conditions(mission, args.episodes, args.seed)
    result = compare_fleet(mission, policies, cond, seed=args.seed)
    result["policy_sources"] = dict(zip(policies, args.policy, strict=True))
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"{mission.name}: {mission.n_chargers} chargers, {result['n_episodes']} episodes on common random numbers "
          f"(seed {args.seed})")
    w = max(10, *(len(k) for k in policies))
    print(f"  {'policy':<{w}}  {'mean min':>9} {'SE':>6}  {'min min':>8} {'SE':>6}  {'Jain':>6}  {'harvested Wh':>12}"
          f"  {'occupancy':>9}")
    for name, v in result["policies"].items():
        print(f"  {name:<{w}}  {v['mean_min']['mean']:9.3f} {v['mean_min']['se']:6.3f}  {v['min_min']['mean']:8.3f} "
              f"{v['min_min']['se']:6.3f}  {v['jain']['mean']:6.4f}  {v['harvested_wh']['mean']:12.3f}  "
              f"{100 * v['occupancy_share']:8.2f}%")
    if result["paired"]:
        print("paired differences (a - b) in mean flying time, 'better' only beyond 3 paired SE "
              f"(also in --json: {', '.join(METRICS)}):")
        for d in result["paired"]:
            m = d["mean_min"]
            z = "" if m["z"] is None else f"  z {m['z']:+7.1f}"
            print(f"  {d['a']:>{w}} - {d['b']:<{w}}  {m['diff']:+8.4f} ± {m['se']:.4f} min{z}  {d['verdict']}")
    return 0
