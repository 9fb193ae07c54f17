"""Joint tabular Q-learning for fleets (docs/model.md, "Fleets"): one table over the joint state and the
joint move of every charger, where it fits in memory.

State: the chargers' joint cell (ordered, ``sum_k c_k * cells^(K-1-k)``) x the rUAVs' battery levels;
action: the joint move (``9^K``). Moving rUAVs are not in the state (docs/model.md keeps the tabular
state as joint cells x levels): a table learns the average over where they are. For one charger and
static rUAVs this is ``sim.learn.qlearning`` exactly, the same Q-table bit for bit.

Where tables stop: ``TABLE_MAX_BYTES`` (D, 1 GiB of float64 for Q plus the same again in int64
visit counts under the decaying learning rate). fleet-2x6 needs 16^2 x 5^6 x 81 x 8 B = 2.6 GB and
city-10x10 10^6 x 5^20 x 729 x 8 B (~5e20 B): both are for the network learner.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np

from companion.core.errors import UserError
from sim.engine import kernels as fe
from sim.evaluate.fleet import mask_table
from sim.learn.qlearning import STREAM_TRAIN, Protocol, get_protocol, stream
from sim.model.reference import ModelArrays, model_arrays

TABLE_MAX_BYTES = 1 << 30


def table_fits(fa: ModelArrays) -> bool:
    return fa.table_bytes <= TABLE_MAX_BYTES


def check_table_fits(mission, fa: ModelArrays) -> None:
    if not table_fits(fa):
        raise UserError(
            f"{mission.source}: a joint Q-table needs {fa.n_table_states:,} states x {fa.n_joint_actions} joint moves "
            f"= {fa.table_bytes / 1e9:.3g} GB, over the {TABLE_MAX_BYTES / 1e9:.2g} GB limit of tables: "
            "train the network learner instead (--learner dqn)")


@dataclass
class FleetTrainResult:
    q: np.ndarray  # float64 [table states, 9^K]; 0 at unavailable joint moves
    episode_flying_time_min: np.ndarray
    epsilon: np.ndarray
    protocol: Protocol
    seed: int
    steps: int
    seconds: float


def train_table(mission, protocol: str | Protocol = "decay", seed: int = 0, episodes: int | None = None,
                progress: bool = False, chunk_episodes: int | None = None) -> FleetTrainResult:
    """Train a joint Q-table with a ``sim.learn.qlearning`` protocol; chunks change nothing (state carried over)."""
    fa = model_arrays(mission)
    check_table_fits(mission, fa)
    proto = get_protocol(protocol, mission) if isinstance(protocol, str) else protocol
    if episodes is not None:
        if episodes < 1:
            raise UserError(f"--episodes: expected a positive number of episodes, got {episodes}")
        proto = proto.with_episodes(episodes)
    q = mask_table(fa, np.zeros((fa.n_table_states, fa.n_joint_actions)))
    alpha = proto.alpha_table()
    visits = np.zeros(q.shape if alpha.size > 1 else (1, 1), dtype=np.int64)
    eps = proto.eps_schedule()
    rng = stream(seed, STREAM_TRAIN)
    listed = mission.chargers.start_cells
    cells = np.array([r * mission.grid.cols + c for r, c in listed] if listed else [-1] * fa.n_chargers,
                     dtype=np.int64)
    W = fe.kernel_args(fa)
    flying = np.empty(proto.episodes)
    chunk = chunk_episodes or (max(1, proto.episodes // 100) if progress else proto.episodes)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=proto.episodes, file=sys.stderr, unit="ep", desc=f"train {mission.name} (joint table)",
                   dynamic_ncols=True, mininterval=0.25)
    fe.train_kernel(q, visits, eps[:0], alpha, proto.gamma, rng, cells, W, flying[:0])  # compile first
    steps, seconds = 0, 0.0
    try:
        for k0 in range(0, proto.episodes, chunk):
            k1 = min(proto.episodes, k0 + chunk)
            t0 = time.perf_counter()
            steps += int(fe.train_kernel(q, visits, eps[k0:k1], alpha, proto.gamma, rng, cells, W, flying[k0:k1]))
            seconds += time.perf_counter() - t0
            if bar is not None:
                bar.update(k1 - k0)
                bar.set_postfix_str(f"flying {flying[max(0, k1 - 1000):k1].mean():.2f} min", refresh=False)
    finally:
        if bar is not None:
            bar.close()
    return FleetTrainResult(np.where(np.isfinite(q), q, 0.0), flying, eps, proto, int(seed), steps, seconds)


def table_metadata(result: FleetTrainResult, fa: ModelArrays) -> dict:
    last = result.episode_flying_time_min[-max(1, len(result.episode_flying_time_min) // 10):]
    return {"learner": "joint-table", "protocol": result.protocol.name, "parameters": result.protocol.to_dict(),
            "seed": result.seed, "episodes": result.protocol.episodes, "steps": result.steps,
            "n_chargers": fa.n_chargers, "final_mean_flying_time_min": float(last.mean()),
            "trainer": "sim.learn.joint_tabular (numba kernel sim.engine.kernels.train_kernel)"}
