"""``tuav train``: train a Q-table or a network for a mission and write it as a policy file."""

from __future__ import annotations

import argparse
import sys

from companion.core.errors import UserError
from companion.core.mission import load_mission
from companion.core.policy_file import save_policy


def add_arguments(p: argparse.ArgumentParser) -> None:
    from sim.learn.qlearning import PROTOCOLS

    p.add_argument("--mission", required=True, metavar="YAML", help="mission config")
    p.add_argument("--seed", type=int, default=0, help="training seed (numpy SeedSequence); default 0")
    from sim.learn.registry import DEFAULTS

    network = ", ".join(f"{name} {cfg.episodes}" for name, cfg in DEFAULTS.items())
    p.add_argument("--episodes", type=int, default=None,
                   help=f"number of training episodes (default: the protocol's, or the network learner's: {network}; "
                        "the eps schedule is stretched to fit)")
    p.add_argument("--protocol", default="paper", choices=PROTOCOLS,
                   help="training protocol: 'paper' (the paper's, from the mission's qlearning section; the default) "
                        "or 'decay' (learning rate 1/visits^0.6, the shipped policies' protocol)")
    p.add_argument("--out", required=True, metavar="FILE", help="policy file to write (.npz)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--learner", default="table", choices=("table", "dqn", "dqfd", "residual"),
                   help="fleet missions: 'table' (joint tabular Q-learning, where the table fits; the default), "
                        "'dqn' (the network learner, sim.learn.dqn), 'dqfd' (the network learner taught by "
                        "most-battery-first, sim.learn.dqfd) or 'residual' (a network correcting "
                        "most-battery-first, sim.learn.residual)")
    _add_network_arguments(p.add_argument_group(
        "network learners' hyper-parameters (--learner dqn, dqfd, residual; default: the learner's own, "
        "sim.learn.deep_q.DQNConfig; each is also a sweep key learner.NAME)"))


def _widths(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated layer widths such as 128,128, got {text!r}") \
            from None


def _add_network_arguments(g) -> None:
    from sim.learn.deep_q import config_fields
    from sim.learn.registry import DEFAULTS

    for f in config_fields():
        if f.name == "episodes":
            continue  # --episodes serves every learner
        kind = {"int": int, "float": float, "float | None": float, "tuple[int, ...]": _widths}[f.type]
        defaults = ", ".join(f"{name} {_shown(getattr(DEFAULTS[name], f.name))}" for name in f.metadata["learners"])
        g.add_argument(f"--{f.name.replace('_', '-')}", type=kind, default=None, metavar="N",
                       help=f"{f.metadata['help']} (default: {defaults})")


def _shown(v) -> str:
    if v is None:
        return "the mission's qlearning.gamma"
    return ",".join(str(x) for x in v) if isinstance(v, tuple) else f"{v:g}"


def _network_overrides(args: argparse.Namespace) -> dict:
    from sim.learn.deep_q import config_fields

    return {f.name: getattr(args, f.name) for f in config_fields() if f.name != "episodes"}


def run(args: argparse.Namespace) -> int:
    from sim.learn.qlearning import train, training_metadata

    mission = load_mission(args.mission)
    if args.seed < 0:
        raise UserError(f"--seed: expected a non-negative integer, got {args.seed}")
    given = [k for k, v in _network_overrides(args).items() if v is not None]
    if given and args.learner == "table":
        raise UserError(f"--{given[0].replace('_', '-')}: a network learner's parameter (use --learner dqn, dqfd "
                        "or residual)")
    if not mission.is_paper_shaped or args.learner != "table":
        return _run_fleet(args, mission)
    result = train(mission, args.protocol, seed=args.seed, episodes=args.episodes, progress=not args.no_progress)
    meta = training_metadata(result)
    try:
        path = save_policy(args.out, result.q, mission, meta)
    except OSError as e:
        raise UserError(f"--out: cannot write {args.out}: {e}") from None
    print(f"trained {mission.name} ({result.protocol.name}, seed {result.seed}): {result.protocol.episodes} episodes, "
          f"{result.steps} steps in {result.seconds:.2f} s ({result.steps / max(result.seconds, 1e-9) / 1e6:.1f} M "
          f"steps/s); last 10% of episodes fly {meta['final_mean_flying_time_min']:.2f} min on average; "
          f"wrote {path}", file=sys.stdout)
    return 0


def _save(args, save, *what):
    try:
        return save(args.out, *what)
    except OSError as e:
        raise UserError(f"--out: cannot write {args.out}: {e}") from None


def _run_fleet(args: argparse.Namespace, mission) -> int:
    """Fleets and moving rUAVs: the joint table where it fits, or the network learner."""
    from sim.model.reference import model_arrays

    fa = model_arrays(mission)
    if args.learner != "table":
        from companion.core.network_policy import save_network_policy
        from sim.learn.registry import TRAINERS, configured

        config = configured(args.learner, _network_overrides(args))
        result = TRAINERS[args.learner](mission, seed=args.seed, episodes=args.episodes,
                                        progress=not args.no_progress, config=config)
        path = _save(args, save_network_policy, result.network, mission, result.metadata)
        print(f"trained {mission.name} ({args.learner}, seed {args.seed}): {result.env_steps} env steps "
              f"in {result.seconds:.1f} s; "
              f"greedy evaluation {result.metadata['final_greedy_mean_flying_time_min']:.2f} min; wrote {path}")
        return 0
    from sim.learn.joint_tabular import table_metadata, train_table

    result = train_table(mission, args.protocol, seed=args.seed, episodes=args.episodes, progress=not args.no_progress)
    meta = table_metadata(result, fa)
    path = _save(args, save_policy, result.q, mission, meta)
    print(f"trained {mission.name} (joint table, {result.protocol.name}, seed {result.seed}): "
          f"{result.protocol.episodes} episodes, {result.steps} steps in {result.seconds:.2f} s; last 10% of episodes "
          f"fly {meta['final_mean_flying_time_min']:.2f} min on average; wrote {path}")
    return 0
