"""Tabular Q-learning of a mission (docs/model.md, "Q-learning"): protocols and the training driver.

The hot loop is the engine's one-charger fast path ``sim.engine.kernels.train_one_kernel``; this module
turns a protocol into the kernel's schedules (eps per episode, learning rate per visit), trains
in chunks so that a progress bar can show the running mean flying time, and packages the result
for ``companion.core.policy_file``. Chunking changes nothing: the kernel carries Q, the visit counts
and the Generator across chunks, so the same seed gives a bit-identical Q-table whatever the
chunk size.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass

import numpy as np

from companion.core.errors import UserError
from sim.engine import kernels as engine
from sim.model import reference as model

# conditions and the random baseline never share random numbers.
STREAM_TRAIN = 0
STREAM_CONDITIONS = 1
STREAM_RANDOM_POLICY = 2

ALPHA_TABLE_MAX = 1 << 20  # visits beyond this keep the last learning rate


def stream(seed: int, key: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(int(seed), spawn_key=(key,))))


@dataclass(frozen=True)
class Protocol:
    """A training protocol.

    eps_k = eps_end + (eps_start - eps_end) * max(0, 1 - k / eps_zero_episode) for episode k;
    the learning rate of the v-th update (v = 0, 1, ...) of a (state, action) pair is
    max(alpha_min, alpha * (1 + v)^-alpha_decay): alpha_decay = 0 is the paper's constant rate.
    """

    name: str
    episodes: int
    eps_zero_episode: int
    alpha: float
    gamma: float
    eps_start: float = 1.0
    eps_end: float = 0.0
    alpha_decay: float = 0.0
    alpha_min: float = 0.0
    description: str = ""

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def eps_schedule(self) -> np.ndarray:
        k = np.arange(self.episodes, dtype=np.float64)
        return self.eps_end + (self.eps_start - self.eps_end) * np.maximum(0.0, 1.0 - k / self.eps_zero_episode)

    def alpha_table(self) -> np.ndarray:
        if self.alpha_decay == 0.0:
            return np.array([self.alpha])
        v = np.arange(ALPHA_TABLE_MAX, dtype=np.float64)
        table = np.maximum(self.alpha_min, self.alpha * (1.0 + v) ** -self.alpha_decay)
        if self.alpha_min > 0.0:
            end = int(np.argmax(table <= self.alpha_min)) if (table <= self.alpha_min).any() else table.size - 1
            table = table[: end + 1]
        return table

    def with_episodes(self, episodes: int) -> Protocol:
        """The same protocol over another number of episodes: the eps schedule is stretched (D)."""
        if episodes == self.episodes:
            return self
        zero = max(1, round(self.eps_zero_episode * episodes / self.episodes))
        return dataclasses.replace(self, episodes=int(episodes), eps_zero_episode=zero)


# The improved protocol (docs/training.md has the measurements behind it).
IMPROVED = "decay"
PROTOCOLS: tuple[str, ...] = ("paper", IMPROVED)
# The shipped policies' protocol; `tuav train` itself defaults to the paper's (sim/commands/train.py).
DEPLOYMENT_PROTOCOL: str = IMPROVED


def get_protocol(name: str, mission) -> Protocol:
    ql = mission.qlearning
    if name == "paper":
        return Protocol(name="paper", episodes=ql.episodes, eps_zero_episode=ql.eps_zero_episode,
                        alpha=ql.alpha, gamma=ql.gamma,
                        description="the paper's: eps linear 1 -> 0, constant learning rate (mission qlearning)")
    if name == IMPROVED:
        return Protocol(name=IMPROVED, episodes=ql.episodes, eps_zero_episode=ql.eps_zero_episode,
                        alpha=1.0, alpha_decay=0.6, alpha_min=0.0, gamma=ql.gamma,
                        description=("the paper's eps schedule and gamma, "
                                     "learning rate 1/visits^0.6 per (state, action)"))
    raise UserError(f"--protocol: unknown training protocol {name!r} (expected one of: {', '.join(PROTOCOLS)})")


@dataclass
class TrainResult:
    q: np.ndarray  # float64 [states, 9]; 0 at unavailable actions
    episode_flying_time_min: np.ndarray  # float64 [episodes]: mean over rUAVs, per training episode
    epsilon: np.ndarray  # float64 [episodes]
    protocol: Protocol
    seed: int
    steps: int
    seconds: float  # kernel time (compile excluded after the first run: numba caches on disk)


def train(mission, protocol: str | Protocol = "paper", seed: int = 0, episodes: int | None = None,
          progress: bool = False, chunk_episodes: int | None = None) -> TrainResult:
    proto = get_protocol(protocol, mission) if isinstance(protocol, str) else protocol
    if episodes is not None:
        if episodes < 1:
            raise UserError(f"--episodes: expected a positive number of episodes, got {episodes}")
        proto = proto.with_episodes(episodes)
    m = model.model_arrays(mission)
    q = engine.mask_q(m, np.zeros((m.n_states, engine.N_ACTIONS)))
    visits = np.zeros(q.shape, dtype=np.int64)
    eps = proto.eps_schedule()
    alpha = proto.alpha_table()
    rng = stream(seed, STREAM_TRAIN)
    flying = np.empty(proto.episodes)
    chunk = chunk_episodes or (max(1, proto.episodes // 100) if progress else proto.episodes)

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=proto.episodes, file=sys.stderr, unit="ep", desc=f"train {mission.name} ({proto.name})",
                   dynamic_ncols=True, mininterval=0.25)
    # Compile (or load from numba's on-disk cache) before the clock starts: zero episodes.
    engine.run_training(m, q, visits, eps[:0], alpha, proto.gamma, rng, flying[:0])
    steps = 0
    seconds = 0.0
    try:
        for k0 in range(0, proto.episodes, chunk):
            k1 = min(proto.episodes, k0 + chunk)
            t0 = time.perf_counter()
            steps += engine.run_training(m, q, visits, eps[k0:k1], alpha, proto.gamma, rng, flying[k0:k1])
            seconds += time.perf_counter() - t0
            if bar is not None:
                bar.update(k1 - k0)
                recent = flying[max(0, k1 - 1000):k1]  # running mean over the last 1000 episodes
                bar.set_postfix_str(f"flying {recent.mean():.2f} min, eps {eps[k1 - 1]:.2f}", refresh=False)
    finally:
        if bar is not None:
            bar.close()
    return TrainResult(q=engine.unmask_q(q), episode_flying_time_min=flying, epsilon=eps, protocol=proto,
                       seed=int(seed), steps=steps, seconds=seconds)


def training_metadata(result: TrainResult) -> dict:
    """The ``training`` block of a policy file: protocol, its parameters, the seed, what it gave."""
    last = result.episode_flying_time_min[-max(1, len(result.episode_flying_time_min) // 10):]
    return {
        "protocol": result.protocol.name,
        "parameters": result.protocol.to_dict(),
        "seed": result.seed,
        "episodes": result.protocol.episodes,
        "steps": result.steps,
        "final_mean_flying_time_min": float(last.mean()),
        "trainer": "sim.learn.qlearning (numba kernel sim.engine.kernels.train_one_kernel)",
    }
