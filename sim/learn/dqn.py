"""A DQN-family learner for fleets, in numpy: one network shared by the chargers, a head per charger.

Why numpy and not JAX/flax/optax (measured on this machine, docs/fleets.md): the network is a
two-hidden-layer perceptron of ~30 k weights, whose forward pass the companion must run in numpy
anyway; JAX + flax + optax install as 858 MB of CPU wheels in 58 s, and every jit compile costs
seconds, for matrix products that numpy's BLAS does in microseconds. The episodes are stepped by
the compiled fleet engine with the network's forward pass compiled into it (``collect_kernel``), a
batch of episodes per call, so data collection never leaves numba.

The learner (D, every choice here is the project's):
- Q(o, a) = sum_k Q_k(o, a_k): one MLP (ReLU, hidden ``HIDDEN``) from docs/model.md's fleet observation
  to 9 values per charger (a value-decomposition, VDN-style, of the joint move); the joint move is
  chosen charger by charger under the joint-move rule (``companion.core.network_policy.choose_joint``);
- double-DQN targets ``r * REWARD_SCALE + gamma * sum_k Q_target_k(o', argmax_a Q_k(o', a))``, the
  argmax over the moves available after the step (on the grid, into no other charger's cell)
  (0 after the last step), Huber loss, Adam with the global gradient norm clipped at ``GRAD_CLIP``, a
  target network copied every ``TARGET_EVERY`` updates;
- epsilon-greedy exploration (the random policy's draws) linear from 1 to ``EPS_END`` over the first
  ``EPS_FRACTION`` of the episodes; a replay buffer of ``BUFFER`` transitions;
- every ``EVAL_EVERY`` episodes the greedy network flies ``EVAL_EPISODES`` fixed training-stream
  episodes; the best of these evaluations is the policy kept (the final evaluation uses other
  episodes: ``tuav evaluate``'s common random numbers).
Seeded: one SeedSequence spawns the initial weights, the episodes and the minibatches, so the same
seed gives the same network on this machine.
"""

from __future__ import annotations

import itertools
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from companion.core.errors import UserError
from companion.core.network_policy import NetworkPolicy, architecture_of
from sim.engine import kernels as fe
from sim.evaluate.fleet import sample_start_cells
from sim.learn.qlearning import STREAM_TRAIN
from sim.model.reference import ModelArrays, model_arrays

HIDDEN = (128, 128)
REWARD_SCALE = 0.1
LEARNING_RATE = 1e-4
GRAD_CLIP = 10.0  # global gradient norm
BATCH = 256
BUFFER = 200_000
TARGET_EVERY = 1000
EPS_END = 0.05
EPS_FRACTION = 0.6
EPISODES_PER_COLLECT = 8
STEPS_PER_UPDATE = 8  # env steps collected per gradient step
EVAL_EVERY = 200
EVAL_EPISODES = 200
DEFAULT_EPISODES = 3000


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


def init_weights(sizes, rng: np.random.Generator) -> list[np.ndarray]:
    """He-uniform weights, zero biases."""
    out = []
    for d_in, d_out in itertools.pairwise(sizes):
        lim = np.sqrt(6.0 / d_in)
        out += [rng.uniform(-lim, lim, size=(d_in, d_out)), np.zeros(d_out)]
    return out


def forward_all(weights, x):
    """Activations of every layer (for backprop); the last is the output."""
    acts = [x]
    h = x
    n_layers = len(weights) // 2
    for li in range(n_layers):
        h = h @ weights[2 * li] + weights[2 * li + 1]
        if li < n_layers - 1:
            h = np.maximum(h, 0.0)
        acts.append(h)
    return acts


def _grads(weights, acts, d_out):
    grads = [None] * len(weights)
    g = d_out
    n_layers = len(weights) // 2
    for li in range(n_layers - 1, -1, -1):
        grads[2 * li] = acts[li].T @ g
        grads[2 * li + 1] = g.sum(axis=0)
        if li > 0:
            g = (g @ weights[2 * li].T) * (acts[li] > 0.0)
    return grads


class Adam:
    def __init__(self, weights, lr):
        self.lr = lr
        self.m = [np.zeros_like(w) for w in weights]
        self.v = [np.zeros_like(w) for w in weights]
        self.t = 0

    def step(self, weights, grads, b1=0.9, b2=0.999, eps=1e-8):
        self.t += 1
        c1 = 1.0 - b1**self.t
        c2 = 1.0 - b2**self.t
        for w, g, m, v in zip(weights, grads, self.m, self.v, strict=True):
            m *= b1
            m += (1.0 - b1) * g
            v *= b2
            v += (1.0 - b2) * g * g
            w -= self.lr * (m / c1) / (np.sqrt(v / c2) + eps)


def double_dqn_targets(weights, target, o2, next_mask, r, d, gamma: float, k: int) -> np.ndarray:
    """``r + gamma * sum_k Q_target_k(o2, argmax_a Q_k(o2, a))`` (0 after the last step), the argmax over the
    moves available after the step only: the others are never taken, so never trained, and their
    arbitrary values would inflate every target."""
    m = o2.shape[0]
    q_next_online = forward_all(weights, o2)[-1].reshape(m, k, 9)
    q_next_target = forward_all(target, o2)[-1].reshape(m, k, 9)
    a2 = np.where(next_mask, q_next_online, -np.inf).argmax(axis=2)
    nxt = np.take_along_axis(q_next_target, a2[:, :, None], axis=2)[:, :, 0].sum(axis=1)
    return r + gamma * np.where(d, 0.0, nxt)


def clipped_adam_step(opt: Adam, weights, grads) -> None:
    """One Adam step with the global gradient norm clipped at ``GRAD_CLIP``."""
    norm = np.sqrt(sum(float((g * g).sum()) for g in grads))
    if norm > GRAD_CLIP:
        grads = [g * (GRAD_CLIP / norm) for g in grads]
    opt.step(weights, grads)


def _episodes(fa: ModelArrays, mission, rng: np.random.Generator, count: int):
    lo, hi = fa.init_lo_wh, fa.init_hi_wh
    battery = rng.uniform(lo, hi, size=(count, fa.n_ruavs))
    cells = sample_start_cells(rng, fa.n_cells, fa.n_chargers, count)
    listed = mission.chargers.start_cells
    if listed is not None:
        cells[:] = [r * mission.grid.cols + c for r, c in listed]
    keys = rng.integers(0, np.iinfo(np.int64).max, size=count, dtype=np.int64).astype(np.uint64)
    return np.ascontiguousarray(battery), np.ascontiguousarray(cells, dtype=np.int64), keys


def next_masks(fa: ModelArrays, obs: np.ndarray) -> np.ndarray:
    """bool [m, K, 9] from observations: per charger the on-grid moves that enter no other charger's cell
    (a dropped charger: hover only); the cells are read back from the scaled (row, col)."""
    k = fa.n_chargers
    rows = np.rint(obs[:, 0:3 * k:3] * max(1, fa.rows - 1)).astype(np.int64)
    cols = np.rint(obs[:, 1:3 * k:3] * max(1, fa.cols - 1)).astype(np.int64)
    cells = rows * fa.cols + cols  # [m, K]
    nxt = fa.next_cell[cells]  # [m, K, 9]
    mask = nxt >= 0
    for j in range(k):
        for o in range(k):
            if o != j:
                mask[:, j, :] &= nxt[:, j, :] != cells[:, o, None]
    dropped = obs[:, 2:3 * k:3] < 0.5
    hover_only = np.zeros(9, dtype=bool)
    hover_only[4] = True
    mask = np.where(dropped[:, :, None], hover_only[None, None, :], mask)
    return mask


def greedy_mean_flying_min(fa: ModelArrays, weights, battery, cells, keys, kind: int = fe.KIND_NETWORK,
                           prior_bonus: float = 0.0) -> float:
    """Mean flying time (min) of the greedy network (with a prior's bonus), or of the baseline ``kind``
    (weights None)."""
    e = battery.shape[0]
    ft = np.empty((e, fa.n_ruavs))
    hv = np.empty(e)
    st = np.empty(e, dtype=np.int64)
    flat, sizes = fe.NO_NET if weights is None else fe.net_flat(weights, prior_bonus)
    fe.evaluate_kernel(kind, np.zeros((1, 1)), battery, cells, keys, np.random.default_rng(0),
                       fe.kernel_args(fa), ft, hv, st, flat, sizes)
    return float(ft.mean())


class EpisodeBatches:
    """Up to ``EPISODES_PER_COLLECT`` episodes of a network at a time, stepped by the compiled engine
    (``collect_kernel``) into these arrays: row r of ``obs`` is the observation before step r."""

    def __init__(self, fa: ModelArrays, mission, n_obs: int | None = None):
        self.fa, self.mission = fa, mission
        self.t_max = fa.max_steps()
        self.W = fe.kernel_args(fa)
        rows = EPISODES_PER_COLLECT * (self.t_max + 1)
        self.obs = np.zeros((rows, 3 * fa.n_chargers + 4 * fa.n_ruavs if n_obs is None else n_obs))
        self.action = np.zeros(rows, dtype=np.int64)
        self.reward = np.zeros(rows)
        self.done = np.zeros(rows, dtype=np.bool_)
        self.steps = np.zeros(EPISODES_PER_COLLECT, dtype=np.int64)
        self.flying_min = np.zeros((EPISODES_PER_COLLECT, fa.n_ruavs))

    def collect(self, weights, eps: float, count: int, env_rng, explore_rng, prior_bonus: float = 0.0) -> int:
        """``count`` new episodes with exploration ``eps``; returns the rows used."""
        battery, cells, keys = _episodes(self.fa, self.mission, env_rng, count)
        flat, net_sizes = fe.net_flat(weights, prior_bonus)
        return fe.collect_kernel(flat, net_sizes, eps, battery, cells, keys, explore_rng, self.W, self.t_max,
                                 self.obs, self.action, self.reward, self.done, self.steps[:count],
                                 self.flying_min[:count])


class GreedyCurve:
    """The greedy network's evaluations on fixed episodes during training, and the best network so far."""

    def __init__(self, fa: ModelArrays, eval_cond, weights, prior_bonus: float = 0.0):
        self.fa, self.cond, self.prior_bonus = fa, eval_cond, prior_bonus
        self.x: list[int] = []
        self.y: list[float] = []
        self.best_score, self.best_weights = -np.inf, [w.copy() for w in weights]

    def evaluate(self, episode: int, weights) -> None:
        score = greedy_mean_flying_min(self.fa, weights, *self.cond, prior_bonus=self.prior_bonus)
        self.x.append(episode)
        self.y.append(score)
        if score > self.best_score:
            self.best_score, self.best_weights = score, [w.copy() for w in weights]


def progress_bar(progress: bool, episodes: int, desc: str):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=episodes, file=sys.stderr, unit="ep", desc=desc, dynamic_ncols=True, mininterval=0.5)


def train_dqn(mission, seed: int = 0, episodes: int | None = None, progress: bool = False,
              hidden=HIDDEN) -> DQNResult:
    episodes = DEFAULT_EPISODES if episodes is None else episodes
    if episodes < 1:
        raise UserError(f"--episodes: expected a positive number of episodes, got {episodes}")
    fa = model_arrays(mission)
    k = fa.n_chargers
    gamma = mission.qlearning.gamma
    ss = np.random.SeedSequence(int(seed), spawn_key=(STREAM_TRAIN,))
    s_init, s_env, s_batch, s_explore, s_eval = ss.spawn(5)
    sizes = [3 * k + 4 * fa.n_ruavs, *hidden, 9 * k]
    weights = init_weights(sizes, np.random.default_rng(s_init))
    target = [w.copy() for w in weights]
    opt = Adam(weights, LEARNING_RATE)
    env_rng = np.random.default_rng(s_env)
    batch_rng = np.random.default_rng(s_batch)
    explore_rng = np.random.default_rng(s_explore)
    eval_cond = _episodes(fa, mission, np.random.default_rng(s_eval), EVAL_EPISODES)
    d_obs = sizes[0]
    buf_obs = np.zeros((BUFFER, d_obs))
    buf_next = np.zeros((BUFFER, d_obs))
    buf_act = np.zeros((BUFFER, k), dtype=np.int64)
    buf_rew = np.zeros(BUFFER)
    buf_done = np.zeros(BUFFER, dtype=bool)
    buf_mask = np.zeros((BUFFER, k, 9), dtype=bool)  # the moves each charger could take after the step
    size = 0
    head = 0
    batches = EpisodeBatches(fa, mission)
    out_obs, out_action, out_reward, out_done = batches.obs, batches.action, batches.reward, batches.done
    pow9 = 9 ** np.arange(k - 1, -1, -1)
    train_flying = np.zeros(episodes)
    curve = GreedyCurve(fa, eval_cond, weights)
    env_steps = updates = 0
    pending = 0.0
    t0 = time.perf_counter()
    bar = progress_bar(progress, episodes, f"train {mission.name} (dqn)")
    done_eps = 0
    next_eval = 0
    try:
        while done_eps < episodes:
            if done_eps >= next_eval:
                curve.evaluate(done_eps, weights)
                next_eval += EVAL_EVERY
            count = min(EPISODES_PER_COLLECT, episodes - done_eps)
            eps = max(EPS_END, 1.0 - (1.0 - EPS_END) * done_eps / max(1.0, EPS_FRACTION * episodes))
            rows = batches.collect(weights, eps, count, env_rng, explore_rng)
            train_flying[done_eps:done_eps + count] = batches.flying_min[:count].mean(axis=1)
            done_eps += count
            starts = np.flatnonzero(out_action[:rows] >= 0)  # rows that begin a transition
            m = starts.size
            env_steps += m
            idx = (head + np.arange(m)) % BUFFER
            buf_obs[idx] = out_obs[starts]
            buf_next[idx] = out_obs[starts + 1]
            buf_act[idx] = (out_action[starts][:, None] // pow9[None, :]) % 9
            buf_rew[idx] = out_reward[starts] * REWARD_SCALE
            buf_done[idx] = out_done[starts]
            buf_mask[idx] = next_masks(fa, out_obs[starts + 1])
            head = (head + m) % BUFFER
            size = min(BUFFER, size + m)
            pending += m / STEPS_PER_UPDATE
            while pending >= 1.0 and size >= BATCH:
                pending -= 1.0
                b = batch_rng.integers(size, size=BATCH)
                o, o2, a, r, d = buf_obs[b], buf_next[b], buf_act[b], buf_rew[b], buf_done[b]
                y = double_dqn_targets(weights, target, o2, buf_mask[b], r, d, gamma, k)
                acts = forward_all(weights, o)
                q = acts[-1].reshape(BATCH, k, 9)
                q_sa = np.take_along_axis(q, a[:, :, None], axis=2)[:, :, 0]
                err = q_sa.sum(axis=1) - y
                g_err = np.clip(err, -1.0, 1.0) / BATCH  # Huber's derivative
                d_out = np.zeros((BATCH, k, 9))
                np.put_along_axis(d_out, a[:, :, None], g_err[:, None, None] * np.ones((BATCH, k, 1)), axis=2)
                clipped_adam_step(opt, weights, _grads(weights, acts, d_out.reshape(BATCH, 9 * k)))
                updates += 1
                if updates % TARGET_EVERY == 0:
                    target = [w.copy() for w in weights]
            if bar is not None:
                bar.update(count)
                bar.set_postfix_str(f"greedy {curve.y[-1]:.2f} min, eps {eps:.2f}", refresh=False)
    finally:
        if bar is not None:
            bar.close()
    curve.evaluate(done_eps, weights)
    best_score, best_weights = curve.best_score, curve.best_weights
    seconds = time.perf_counter() - t0
    net = NetworkPolicy(tuple(best_weights), k, {})
    meta = {"learner": "dqn", "seed": int(seed), "episodes": int(episodes), "env_steps": int(env_steps),
            "updates": int(updates),  # no wall time: the same seed writes the same file
            "architecture": architecture_of(best_weights, k),
            "parameters": {"hidden": list(hidden), "reward_scale": REWARD_SCALE, "learning_rate": LEARNING_RATE,
                           "batch": BATCH, "grad_clip": GRAD_CLIP, "buffer": BUFFER, "target_every": TARGET_EVERY,
                           "eps_end": EPS_END,
                           "eps_fraction": EPS_FRACTION, "steps_per_update": STEPS_PER_UPDATE, "gamma": gamma,
                           "eval_every": EVAL_EVERY, "eval_episodes": EVAL_EPISODES},
            "final_greedy_mean_flying_time_min": float(best_score),
            "trainer": "sim.learn.dqn (numpy; episodes by sim.engine.kernels.collect_kernel)"}
    return DQNResult(net, np.array(curve.x), np.array(curve.y), train_flying, env_steps, updates, seconds, meta)
