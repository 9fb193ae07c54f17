"""The DQN family's one training loop (``train``) and its hyper-parameters (``DQNConfig``).

The learners ``sim.learn.dqn``, ``sim.learn.dqfd`` and ``sim.learn.residual`` are this loop with a
``Learner`` each: what a transition stores, the network's input, a bonus on the values, an extra
loss term and a phase before the episodes. Everything else is shared, and reads top to bottom in
``train`` (every choice D, the project's):

- Q(o, a) = sum_k Q_k(o, a_k): one MLP (``sim.learn.mlp``) from the fleet observation
  (docs/model.md) to 9 values per charger (a value decomposition, VDN-style, of the joint move); the
  joint move is chosen charger by charger under the joint-move rule
  (``companion.core.network_policy.choose_joint``), by the engine's compiled twin;
- episodes in batches of ``episodes_per_collect``, stepped by the compiled engine with the network's
  forward pass compiled into it (``collect_kernel``), so data collection never leaves numba;
  epsilon-greedy exploration (the random policy's draws), linear from ``eps_start`` to ``eps_end``
  over the first ``eps_fraction`` of the episodes; a replay buffer of ``buffer`` transitions;
- one gradient step per ``steps_per_update`` environment steps: double-DQN targets
  ``r * reward_scale + gamma * sum_k Q_target_k(o', argmax_a Q_k(o', a))`` (0 after the last step),
  the argmax over the moves available after the step, Huber loss, Adam with the global gradient
  norm clipped at ``grad_clip``, a target network copied every ``target_every`` updates;
- every ``eval_every`` episodes the greedy network flies ``eval_episodes`` fixed training-stream
  episodes; the best of these evaluations is the policy kept (the final evaluation uses other
  episodes: ``tuav evaluate``'s common random numbers).

Seeded: one SeedSequence spawns the initial weights, the episodes, the minibatches, the exploration,
the evaluation episodes and the learner's own streams, so the same seed gives the same network (and
the same policy file, byte for byte) on this machine.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from companion.core.errors import UserError
from companion.core.network_policy import NetworkPolicy, architecture_of, observation_size
from sim.engine import kernels as fe
from sim.evaluate.fleet import sample_start_cells
from sim.learn.mlp import Adam, backprop, clipped_adam_step, forward_all, init_weights
from sim.learn.qlearning import STREAM_TRAIN
from sim.model.reference import ModelArrays, model_arrays

NETWORK_LEARNERS = ("dqn", "dqfd", "residual")


def _param(help_text: str, learners: tuple[str, ...] = NETWORK_LEARNERS):
    return {"help": help_text, "learners": learners}


@dataclass(frozen=True)
class DQNConfig:
    """The network learners' hyper-parameters. Each field is a ``tuav train`` flag (``--learning-rate``)
    and a sweep key (``learner.learning_rate``); each learner has its own defaults (``DEFAULTS`` in
    its module). A field's ``learners`` say which learners read it."""

    episodes: int = field(default=3000, metadata=_param("training episodes"))
    hidden: tuple[int, ...] = field(default=(128, 128), metadata=_param("hidden layer widths"))
    gamma: float | None = field(default=None, metadata=_param("discount"))
    reward_scale: float = field(default=0.1, metadata=_param("factor on the learning reward"))
    learning_rate: float = field(default=1e-4, metadata=_param("Adam's learning rate"))
    grad_clip: float = field(default=10.0, metadata=_param("global gradient norm clip"))
    batch: int = field(default=256, metadata=_param("transitions per gradient step"))
    buffer: int = field(default=200_000, metadata=_param("replay buffer transitions"))
    target_every: int = field(default=1000, metadata=_param("updates between target network copies"))
    eps_start: float = field(default=1.0, metadata=_param("exploration at the first episode"))
    eps_end: float = field(default=0.05, metadata=_param("exploration after the schedule"))
    eps_fraction: float = field(default=0.6, metadata=_param("share of the episodes over which eps falls"))
    episodes_per_collect: int = field(default=8, metadata=_param("episodes per compiled collection call"))
    steps_per_update: int = field(default=8, metadata=_param("environment steps per gradient step"))
    eval_every: int = field(default=200, metadata=_param("episodes between greedy evaluations"))
    eval_episodes: int = field(default=200, metadata=_param("episodes of each greedy evaluation"))
    prior_bonus: float = field(default=1.0, metadata=_param("value added to most-battery-first's move",
                                                            ("residual",)))
    keep_se: float = field(default=0.0, metadata=_param("a later greedy evaluation is kept over the first only "
                                                        "beyond this many paired SE of gain over it (0: the best)"))
    demo_episodes: int = field(default=200, metadata=_param("demonstrator episodes", ("dqfd",)))
    pretrain_updates: int = field(default=30000, metadata=_param("updates on the demonstrations first",
                                                                 ("dqfd",)))
    margin: float = field(default=0.05, metadata=_param("large-margin loss margin", ("dqfd",)))
    margin_weight: float = field(default=1.0, metadata=_param("large-margin loss weight", ("dqfd",)))
    demo_share: float = field(default=0.25, metadata=_param("demonstrations' share of a batch after the "
                                                            "pretraining", ("dqfd",)))
    spread_states: int = field(default=200_000, metadata=_param("spread states (demonstration states, "
                                                                "chargers moved)", ("dqfd",)))
    spread_batch: int = field(default=256, metadata=_param("spread states per gradient step", ("dqfd",)))

    def validated(self, where: str = "--") -> DQNConfig:
        """Itself, or a UserError naming the first field out of range (``where`` + its name)."""
        def bad(name, want):
            flag = f"{where}{name.replace('_', '-')}" if where == "--" else f"{where}{name}"
            return UserError(f"{flag}: expected {want}, got {getattr(self, name)!r}")

        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "hidden":
                if not v or not all(isinstance(x, int) and x > 0 for x in v):
                    raise bad(f.name, "positive layer widths")
            elif f.name == "gamma":
                if v is not None and not 0.0 <= v < 1.0:
                    raise bad(f.name, "a value in [0, 1)")
            elif f.name in ("eps_start", "eps_end", "eps_fraction", "demo_share"):
                if not 0.0 <= v <= 1.0:
                    raise bad(f.name, "a value in [0, 1]")
            elif f.name in ("margin", "margin_weight", "pretrain_updates", "prior_bonus", "keep_se"):
                if v < 0:
                    raise bad(f.name, "a non-negative number")
            elif not v > 0:
                raise bad(f.name, "a positive number")
        return self


def config_fields() -> list[dataclasses.Field]:
    return list(dataclasses.fields(DQNConfig))


def training_episodes(fa: ModelArrays, mission, rng: np.random.Generator, count: int):
    """``count`` episodes' (batteries [E, n], start cells [E, K], keys [E]) from a training stream."""
    lo, hi = fa.init_lo_wh, fa.init_hi_wh
    battery = rng.uniform(lo, hi, size=(count, fa.n_ruavs))
    cells = sample_start_cells(rng, fa.n_cells, fa.n_chargers, count)
    listed = mission.chargers.start_cells
    if listed is not None:
        cells[:] = [r * mission.grid.cols + c for r, c in listed]
    keys = rng.integers(0, np.iinfo(np.int64).max, size=count, dtype=np.int64).astype(np.uint64)
    return np.ascontiguousarray(battery), np.ascontiguousarray(cells, dtype=np.int64), keys


def obs_cells(fa: ModelArrays, obs: np.ndarray, first: int, count: int, stride: int) -> np.ndarray:
    """Cells read back from the scaled (row, col) pairs at ``first + stride * i`` of observations [m, ...]."""
    r = np.rint(obs[:, first:first + stride * count:stride] * max(1, fa.rows - 1)).astype(np.int64)
    c = np.rint(obs[:, first + 1:first + 1 + stride * count:stride] * max(1, fa.cols - 1)).astype(np.int64)
    return r * fa.cols + c


def next_masks(fa: ModelArrays, obs: np.ndarray) -> np.ndarray:
    """bool [m, K, 9] from observations: per charger the on-grid moves that enter no other charger's cell
    (a dropped charger: hover only)."""
    k = fa.n_chargers
    cells = obs_cells(fa, obs, 0, k, 3)  # [m, K]
    nxt = fa.next_cell[cells]  # [m, K, 9]
    mask = nxt >= 0
    for j in range(k):
        for o in range(k):
            if o != j:
                mask[:, j, :] &= nxt[:, j, :] != cells[:, o, None]
    dropped = obs[:, 2:3 * k:3] < 0.5
    hover_only = np.zeros(9, dtype=bool)
    hover_only[4] = True
    return np.where(dropped[:, :, None], hover_only[None, None, :], mask)


def greedy_mean_flying_min(fa: ModelArrays, weights, battery, cells, keys, kind: int = fe.KIND_NETWORK,
                           prior_bonus: float = 0.0) -> float:
    """Mean flying time (min) of the greedy network (with a prior's bonus), or of the baseline ``kind``
    (weights None)."""
    return float(greedy_flying_min(fa, weights, battery, cells, keys, kind, prior_bonus).mean())


def greedy_flying_min(fa: ModelArrays, weights, battery, cells, keys, kind: int = fe.KIND_NETWORK,
                      prior_bonus: float = 0.0) -> np.ndarray:
    """Flying times (min) [E, n] of ``greedy_mean_flying_min``'s episodes."""
    e = battery.shape[0]
    ft = np.empty((e, fa.n_ruavs))
    hv = np.empty(e)
    st = np.empty(e, dtype=np.int64)
    flat, sizes = fe.NO_NET if weights is None else fe.net_flat(weights, prior_bonus)
    fe.evaluate_kernel(kind, np.zeros((1, 1)), battery, cells, keys, np.random.default_rng(0),
                       fe.kernel_args(fa), ft, hv, st, flat, sizes)
    return ft


class EpisodeBatches:
    """Up to ``per_collect`` episodes of a network at a time, stepped by the compiled engine
    (``collect_kernel``) into these arrays: row r of ``obs`` is the observation before step r."""

    def __init__(self, fa: ModelArrays, mission, n_obs: int | None = None, per_collect: int = 8):
        self.fa, self.mission = fa, mission
        self.t_max = fa.max_steps()
        self.W = fe.kernel_args(fa)
        rows = per_collect * (self.t_max + 1)
        self.obs = np.zeros((rows, observation_size(fa.n_chargers, fa.n_ruavs, "fleet-v1") if n_obs is None else n_obs))
        self.action = np.zeros(rows, dtype=np.int64)
        self.reward = np.zeros(rows)
        self.done = np.zeros(rows, dtype=np.bool_)
        self.steps = np.zeros(per_collect, dtype=np.int64)
        self.flying_min = np.zeros((per_collect, fa.n_ruavs))

    def collect(self, weights, eps: float, count: int, env_rng, explore_rng, prior_bonus: float = 0.0) -> int:
        """``count`` new episodes with exploration ``eps``; returns the rows used."""
        battery, cells, keys = training_episodes(self.fa, self.mission, env_rng, count)
        flat, net_sizes = fe.net_flat(weights, prior_bonus)
        return fe.collect_kernel(flat, net_sizes, eps, battery, cells, keys, explore_rng, self.W, self.t_max,
                                 self.obs, self.action, self.reward, self.done, self.steps[:count],
                                 self.flying_min[:count])


class GreedyCurve:
    """The greedy network's evaluations on fixed episodes during training, and the network kept: the best
    so far, and with ``keep_se`` > 0 only if its paired gain over the first evaluation (a prior's
    policy, for the residual learner) on these episodes is beyond ``keep_se`` standard errors."""

    def __init__(self, fa: ModelArrays, eval_cond, weights, prior_bonus: float = 0.0, keep_se: float = 0.0):
        self.fa, self.cond, self.prior_bonus, self.keep_se = fa, eval_cond, prior_bonus, keep_se
        self.x: list[int] = []
        self.y: list[float] = []
        self.first: np.ndarray | None = None  # the first evaluation's per-episode means
        self.best_score, self.best_weights, self.best_index = -np.inf, [w.copy() for w in weights], 0

    def evaluate(self, episode: int, weights) -> None:
        ft = greedy_flying_min(self.fa, weights, *self.cond, prior_bonus=self.prior_bonus)
        score = float(ft.mean())
        self.x.append(episode)
        self.y.append(score)
        if self.first is None:
            self.first = ft.mean(axis=1)
        elif self.keep_se > 0.0:
            d = ft.mean(axis=1) - self.first
            if not d.mean() > self.keep_se * d.std(ddof=1) / np.sqrt(d.size):
                return  # not clearly better than the start: the start stays in the running
        if score > self.best_score:
            self.best_score, self.best_weights, self.best_index = score, [w.copy() for w in weights], len(self.x) - 1


class Replay:
    """A ring buffer of transitions: named columns of ``capacity`` rows (obs, next, act, rew, done, mask
    and a learner's own)."""

    def __init__(self, capacity: int, columns: dict[str, tuple[tuple[int, ...], type]]):
        self.capacity = capacity
        self.data = {name: np.zeros((capacity, *shape), dtype=dtype) for name, (shape, dtype) in columns.items()}
        self.size = 0
        self.head = 0

    def add(self, rows: dict[str, np.ndarray]) -> int:
        m = len(rows["obs"])
        idx = (self.head + np.arange(m)) % self.capacity
        for name, values in rows.items():
            self.data[name][idx] = values
        self.head = (self.head + m) % self.capacity
        self.size = min(self.capacity, self.size + m)
        return m

    def rows(self, b: np.ndarray) -> dict[str, np.ndarray]:
        return {name: col[b] for name, col in self.data.items()}


@dataclass
class DQNResult:
    network: NetworkPolicy
    curve_episodes: np.ndarray  # training episodes at each greedy evaluation
    curve_greedy_min: np.ndarray  # the greedy network's mean flying time there
    train_flying_min: np.ndarray  # per training episode (exploring)
    env_steps: int
    updates: int
    seconds: float
    metadata: dict = field(default_factory=dict)
    pretrain_seconds: float = 0.0


@dataclass
class Run:
    """What a learner's hooks may read and use during ``train``."""

    mission: object
    fa: ModelArrays
    cfg: DQNConfig
    gamma: float
    streams: dict[str, np.random.SeedSequence]
    batch_rng: np.random.Generator
    update: object  # update(batch): one gradient step on a batch of transitions


class Learner:
    """The plain DQN's hooks (``sim.learn.dqn``); the other learners override some of them."""

    name = "dqn"
    defaults = DQNConfig()
    observation = "fleet-v1"
    trainer = "sim.learn.dqn (numpy; episodes by sim.engine.kernels.collect_kernel)"
    # the policy file's "parameters", in order: DQNConfig fields ("gamma": the one used), or fixed texts
    parameters: tuple = ("hidden", "reward_scale", "learning_rate", "batch", "grad_clip", "buffer", "target_every",
                         "eps_end", "eps_fraction", "steps_per_update", "gamma", "eval_every", "eval_episodes")

    def check(self, mission, cfg: DQNConfig) -> None:
        """Refuse a mission or configuration the learner cannot train (UserError)."""

    def gamma(self, mission, cfg: DQNConfig) -> float:
        return mission.qlearning.gamma if cfg.gamma is None else cfg.gamma

    def prior_bonus(self, cfg: DQNConfig) -> float:
        return 0.0

    def layer_sizes(self, fa: ModelArrays, cfg: DQNConfig) -> list[int]:
        return [observation_size(fa.n_chargers, fa.n_ruavs, self.observation), *cfg.hidden, 9 * fa.n_chargers]

    def initial_weights(self, sizes, rng: np.random.Generator) -> list[np.ndarray]:
        return init_weights(sizes, rng)

    def columns(self, fa: ModelArrays) -> dict[str, tuple[tuple[int, ...], type]]:
        """The replay's columns beyond the shared ones."""
        return {}

    def reward(self, fa: ModelArrays, mission, obs, next_obs, reward) -> np.ndarray:
        """The learning reward of transitions (before ``reward_scale``): here the mission's."""
        return reward

    def store(self, fa: ModelArrays, obs, next_obs) -> dict[str, np.ndarray]:
        """The values of ``columns`` for transitions."""
        return {}

    def inputs(self, batch: dict, which: str) -> np.ndarray:
        """The network's input for a batch's ``which`` ("obs" or "next") observations."""
        return batch[which]

    def bonus(self, batch: dict, which: str, cfg: DQNConfig) -> np.ndarray | None:
        """Values [m, K, 9] added to the network's, or None."""
        return None

    def extra_gradient(self, q: np.ndarray, batch: dict, cfg: DQNConfig) -> np.ndarray | None:
        """A further loss term's gradient [rows, K, 9] with respect to the values ``q``, or None."""
        return None

    def prepare(self, run: Run) -> None:
        """Before the episodes (DQfD: the demonstrations and the pretraining)."""

    def sample(self, run: Run, replay: Replay) -> dict:
        """The minibatch of one gradient step."""
        return replay.rows(run.batch_rng.integers(replay.size, size=run.cfg.batch))

    def scores(self, curve: GreedyCurve) -> dict:
        """Metadata entries before the kept policy's figure."""
        return {}

    def summary(self, curve: GreedyCurve) -> dict:
        """Metadata entries after the kept policy's figure."""
        return {}


def transitions(learner: Learner, fa: ModelArrays, mission, reward_scale: float, obs, action, reward, done,
                rows: int) -> dict[str, np.ndarray]:
    """The transitions recorded by ``EpisodeBatches.collect`` (or as it records them), as replay rows."""
    k = fa.n_chargers
    pow9 = 9 ** np.arange(k - 1, -1, -1)
    starts = np.flatnonzero(action[:rows] >= 0)  # rows that begin a transition
    o, o2 = obs[starts], obs[starts + 1]
    return {"obs": o, "next": o2, "act": (action[starts][:, None] // pow9[None, :]) % 9,
            "rew": learner.reward(fa, mission, o, o2, reward[starts]) * reward_scale,
            "done": done[starts], "mask": next_masks(fa, o2), **learner.store(fa, o, o2)}


def replay_columns(learner: Learner, fa: ModelArrays, n_obs: int) -> dict[str, tuple[tuple[int, ...], type]]:
    k = fa.n_chargers
    return {"obs": ((n_obs,), np.float64), "next": ((n_obs,), np.float64), "act": ((k,), np.int64),
            "rew": ((), np.float64), "done": ((), np.bool_),
            "mask": ((k, 9), np.bool_),  # the moves each charger could take after the step
            **learner.columns(fa)}


def train(mission, learner: Learner, config: DQNConfig, seed: int = 0, episodes: int | None = None,
          progress: bool = False) -> DQNResult:
    """Train ``learner`` on ``mission`` with ``config`` (``episodes`` overrides ``config.episodes``)."""
    cfg = config if episodes is None else dataclasses.replace(config, episodes=episodes)
    if cfg.episodes < 1:
        raise UserError(f"--episodes: expected a positive number of episodes, got {cfg.episodes}")
    cfg.validated()
    learner.check(mission, cfg)
    fa = model_arrays(mission)
    k = fa.n_chargers
    gamma = learner.gamma(mission, cfg)
    bonus = learner.prior_bonus(cfg)
    n_obs = observation_size(k, fa.n_ruavs, learner.observation)

    # seeding: one stream per purpose
    names = ("init", "env", "batch", "explore", "eval", "demo", "spread")
    streams = dict(zip(names, np.random.SeedSequence(int(seed), spawn_key=(STREAM_TRAIN,)).spawn(len(names)),
                       strict=True))
    env_rng, batch_rng, explore_rng = (np.random.default_rng(streams[s]) for s in ("env", "batch", "explore"))
    eval_cond = training_episodes(fa, mission, np.random.default_rng(streams["eval"]), cfg.eval_episodes)

    # the network, its target copy and the optimiser
    weights = learner.initial_weights(learner.layer_sizes(fa, cfg), np.random.default_rng(streams["init"]))
    target = [w.copy() for w in weights]
    opt = Adam(weights, cfg.learning_rate)
    updates = 0

    def update(batch: dict) -> None:
        """One gradient step: double-DQN targets, Huber loss (and the learner's own term), clipped Adam."""
        nonlocal target, updates
        n_td = batch["act"].shape[0]  # rows with a transition (DQfD appends rows that have none)
        x2 = learner.inputs(batch, "next")
        q2_online = forward_all(weights, x2)[-1].reshape(n_td, k, 9)
        q2_target = forward_all(target, x2)[-1].reshape(n_td, k, 9)
        b2 = learner.bonus(batch, "next", cfg)
        if b2 is not None:
            q2_online, q2_target = q2_online + b2, q2_target + b2
        a2 = np.where(batch["mask"], q2_online, -np.inf).argmax(axis=2)  # only moves available after the step
        nxt = np.take_along_axis(q2_target, a2[:, :, None], axis=2)[:, :, 0].sum(axis=1)
        y = batch["rew"] + gamma * np.where(batch["done"], 0.0, nxt)
        acts = forward_all(weights, learner.inputs(batch, "obs"))
        rows = acts[-1].shape[0]
        q = acts[-1].reshape(rows, k, 9)
        b = learner.bonus(batch, "obs", cfg)
        if b is not None:
            q = q + b
        a = batch["act"]
        err = np.take_along_axis(q[:n_td], a[:, :, None], axis=2)[:, :, 0].sum(axis=1) - y
        g_err = np.clip(err, -1.0, 1.0) / n_td  # Huber's derivative
        d_out = np.zeros((rows, k, 9))
        np.put_along_axis(d_out[:n_td], a[:, :, None], g_err[:, None, None] * np.ones((n_td, k, 1)), axis=2)
        extra = learner.extra_gradient(q, batch, cfg)
        if extra is not None:
            d_out += extra
        clipped_adam_step(opt, weights, backprop(weights, acts, d_out.reshape(rows, 9 * k)), cfg.grad_clip)
        updates += 1
        if updates % cfg.target_every == 0:
            target = [w.copy() for w in weights]

    run = Run(mission, fa, cfg, gamma, streams, batch_rng, update)
    t0 = time.perf_counter()
    learner.prepare(run)
    pretrain_s = time.perf_counter() - t0

    # the episodes: collect, store, learn; evaluate the greedy network every eval_every episodes
    replay = Replay(cfg.buffer, replay_columns(learner, fa, n_obs))
    batches = EpisodeBatches(fa, mission, n_obs, cfg.episodes_per_collect)
    curve = GreedyCurve(fa, eval_cond, weights, bonus, cfg.keep_se)
    train_flying = np.zeros(cfg.episodes)
    env_steps = 0
    pending = 0.0
    done_eps = next_eval = 0
    bar = _progress_bar(progress, cfg.episodes, f"train {mission.name} ({learner.name})")
    try:
        while done_eps < cfg.episodes:
            if done_eps >= next_eval:
                curve.evaluate(done_eps, weights)
                next_eval += cfg.eval_every
            count = min(cfg.episodes_per_collect, cfg.episodes - done_eps)
            frac = done_eps / max(1.0, cfg.eps_fraction * cfg.episodes)
            eps = max(cfg.eps_end, cfg.eps_start - (cfg.eps_start - cfg.eps_end) * frac)
            rows = batches.collect(weights, eps, count, env_rng, explore_rng, bonus)
            train_flying[done_eps:done_eps + count] = batches.flying_min[:count].mean(axis=1)
            done_eps += count
            m = replay.add(transitions(learner, fa, mission, cfg.reward_scale, batches.obs, batches.action,
                                       batches.reward, batches.done, rows))
            env_steps += m
            pending += m / cfg.steps_per_update
            while pending >= 1.0 and replay.size >= cfg.batch:
                pending -= 1.0
                update(learner.sample(run, replay))
            if bar is not None:
                bar.update(count)
                bar.set_postfix_str(f"greedy {curve.y[-1]:.3f} min (best {curve.best_score:.3f}), eps {eps:.2f}",
                                    refresh=False)
    finally:
        if bar is not None:
            bar.close()
    curve.evaluate(done_eps, weights)
    seconds = time.perf_counter() - t0

    # the kept network and its metadata (no wall time: the same seed writes the same file)
    best = curve.best_weights
    if bonus > 0.0:
        arch = architecture_of(best, k, learner.observation, bonus)
        net = NetworkPolicy(tuple(best), k, {"architecture": arch})
    else:
        arch = architecture_of(best, k)
        net = NetworkPolicy(tuple(best), k, {})
    meta = {"learner": learner.name, "seed": int(seed), "episodes": int(cfg.episodes), "env_steps": int(env_steps),
            "updates": int(updates), "architecture": arch, "parameters": parameters(learner, cfg, gamma),
            **learner.scores(curve), "final_greedy_mean_flying_time_min": float(curve.best_score),
            **learner.summary(curve), "trainer": learner.trainer}
    return DQNResult(net, np.array(curve.x), np.array(curve.y), train_flying, env_steps, updates, seconds, meta,
                     pretrain_s)


def parameters(learner: Learner, cfg: DQNConfig, gamma: float) -> dict:
    """The policy file's record of the hyper-parameters: the learner's list, in its order, then any other
    field set away from the learner's defaults."""
    out = {}
    for entry in learner.parameters:
        if isinstance(entry, tuple):
            out[entry[0]] = entry[1]
        elif entry == "gamma":
            out["gamma"] = gamma
        else:
            out[entry] = _plain(getattr(cfg, entry))
    defaults = learner.defaults
    for f in dataclasses.fields(cfg):
        if f.name not in out and f.name != "episodes" and getattr(cfg, f.name) != getattr(defaults, f.name):
            out[f.name] = _plain(getattr(cfg, f.name))
    return out


def _plain(v):
    return list(v) if isinstance(v, tuple) else v


def _progress_bar(progress: bool, episodes: int, desc: str):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=episodes, file=sys.stderr, unit="ep", desc=desc, dynamic_ncols=True, mininterval=0.5)
