"""``tuav fleet-reproduce``: the fleet table and figures (learners over seeds, every baseline, paired)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from companion.core.errors import UserError

MISSIONS = ("fleet-2x6", "city-10x10", "mobile-5x5", "pair-3x3-dropout")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="results/fleet", help="output folder (default results/fleet)")
    p.add_argument("--missions", nargs="+", default=list(MISSIONS), choices=MISSIONS, help="fleet missions")
    p.add_argument("--seeds", type=int, default=5, help="training seeds 0..N-1 (default 5)")
    p.add_argument("--episodes", type=int, default=10_000, help="common evaluation episodes (default 10000)")
    p.add_argument("--dqn-episodes", type=int, default=None,
                   help="network learners' training episodes (default: the learner's own, sim.learn.residual 800)")
    p.add_argument("--network-learner", default="residual", choices=("dqn", "dqfd", "residual"),
                   help="the learner of the network missions: residual (sim.learn.residual, default), dqn "
                        "(sim.learn.dqn) or dqfd (sim.learn.dqfd)")
    p.add_argument("--policies", default="policies/fleet", metavar="DIR",
                   help="where the first seed's network policy of each mission is written (default policies/fleet)")
    p.add_argument("--render-only", action="store_true",
                   help="only rewrite the table and figures from the fleet_<mission>.json files in --out")
    p.add_argument("--table-episodes", type=int, default=None, help="joint-table training episodes (default the "
                                                                    "mission's qlearning.episodes)")


def run(args: argparse.Namespace) -> int:
    from sim.experiments.fleet_reproduce import render, reproduce

    if args.seeds < 1 or args.episodes < 2:
        raise UserError("--seeds: expected >= 1 and --episodes >= 2")
    if args.render_only:
        render(Path(args.out), Path(args.policies))
        return 0
    res = reproduce(Path(args.out), args.missions, list(range(args.seeds)), args.episodes, args.dqn_episodes,
                    args.table_episodes, log=lambda s: print(s, file=sys.stderr, flush=True),
                    network_learner=args.network_learner, policy_dir=Path(args.policies))
    print(json.dumps({m["mission"]: round(m["policies"]["learned"]["mean_min"]["mean"], 3) for m in res["missions"]}))
    return 0
