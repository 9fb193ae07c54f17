"""DQfD for fleets (deep Q-learning from demonstrations): the DQN of ``sim.learn.dqn`` taught by a baseline.

Why: the plain DQN (``sim.learn.dqn``) learns to find and hover over rUAVs but not whom to charge, and
stays below most-battery-first on every fleet mission (docs/fleets.md). Here (D, every choice is the
project's) the same network (an MLP from docs/model.md's fleet observation to 9 values per charger, the
same policy file and forward pass) is trained with DQfD's two losses (Hester et al., 2018):
- a large-margin loss ``max_a [Q_k(o, a) + margin * (a != a_D)] - Q_k(o, a_D)`` per charger's head,
  towards the demonstrator's move ``a_D`` (most-battery-first). Its rule is a function of the
  observation (``most_battery_first_actions``, tested move for move against the engine), so every
  state is labelled: the demonstrator's episodes, the learner's own (DAgger-style) and "spread
  states" (demonstration states with the chargers moved to random cells: the demonstrator hovers
  99 % of its steps on fleet-2x6, so its episodes alone hold few states that teach where to fly);
- double-DQN temporal-difference targets on real transitions, with the reward (D) the share of
  rUAVs still flying after the step (summed over an episode: the mean flying time in steps, the
  figure the policies are judged by), scaled by ``1 - gamma`` so that Q stays in [0, 1], gamma 0.99.
First ``PRETRAIN_UPDATES`` steps on the demonstrations and spread states, then ``episodes`` of the
learner's own episodes (epsilon-greedy, ``EPS_START`` -> ``EPS_END``) with a share of
demonstrations in every batch; the best greedy evaluation is kept, as in ``sim.learn.dqn``.
Seeded: one SeedSequence for the weights, the demonstrations, the spread states, the episodes,
the minibatches and the evaluation episodes.
"""

from __future__ import annotations

import time

import numpy as np

from companion.core import network_policy
from companion.core.errors import UserError
from companion.core.network_policy import NetworkPolicy, architecture_of
from sim.engine import kernels as fe
from sim.learn import dqn
from sim.learn.qlearning import STREAM_TRAIN
from sim.model.reference import ModelArrays, model_arrays

HIDDEN = (128, 128)
GAMMA = 0.99
REWARD_SCALE = 1.0 - GAMMA  # the learning reward x this: Q in [0, 1]
LEARNING_RATE = 1e-3
BATCH = 256  # transitions per gradient step
BUFFER = 200_000
TARGET_EVERY = 1000
EPS_START = 0.1
EPS_END = 0.01
EPS_FRACTION = 0.6
EPISODES_PER_COLLECT = 8
STEPS_PER_UPDATE = 8
EVAL_EVERY = 100
EVAL_EPISODES = 200
DEFAULT_EPISODES = 100
DEMO_KIND = fe.KIND_MOST_FIRST
DEMO_NAME = "most-battery-first"
DEMO_EPISODES = 200
PRETRAIN_UPDATES = 30000
MARGIN = 0.05
MARGIN_WEIGHT = 1.0
DEMO_SHARE = 0.25  # of every batch after the pretraining
SPREAD_STATES = 200_000
SPREAD_BATCH = 256  # spread states per gradient step (the margin loss only)


def _obs_cells(fa: ModelArrays, obs: np.ndarray, first: int, count: int, stride: int) -> np.ndarray:
    """Cells read back from the scaled (row, col) pairs at ``first + stride * i`` of the observations."""
    return network_policy._obs_cells(fa.rows, fa.cols, obs, first, count, stride)


def most_battery_first_actions(fa: ModelArrays, obs: np.ndarray) -> np.ndarray:
    """int [m, K]: the move most-battery-first takes from each observation
    (``companion.core.network_policy.most_battery_first_moves``): the demonstrator's label for any state."""
    return network_policy.most_battery_first_moves(fa.rows, fa.cols, fa.next_cell, fa.n_chargers, fa.n_ruavs, obs)


def demonstrations(fa: ModelArrays, mission, rng: np.random.Generator, count: int, kind: int):
    """``count`` episodes of a baseline (``kind``), recorded as ``collect_kernel`` records a network's:
    (obs rows, joint actions, rewards, done flags, rows used)."""
    battery, cells, keys = dqn._episodes(fa, mission, rng, count)
    t_max = fa.max_steps()
    k, n = fa.n_chargers, fa.n_ruavs
    n_obs = 3 * k + 4 * n
    W = fe.kernel_args(fa)
    out_obs = np.zeros((count * (t_max + 1), n_obs))
    out_action = np.full(count * (t_max + 1), -1, dtype=np.int64)
    out_reward = np.zeros(count * (t_max + 1))
    out_done = np.ones(count * (t_max + 1), dtype=bool)
    rec = fe.recording(t_max, k, n, n_obs)
    pol = fe.policy_args(kind)
    ft = np.empty(n)
    no_rng = np.random.default_rng(0)  # the claim-rule baselines draw nothing
    row = 0
    for e in range(count):
        steps, _ = fe.run_episode(pol, battery[e], cells[e], keys[e], no_rng, W, fe.no_learning(), rec, ft)
        out_obs[row:row + steps + 1] = rec.obs[:steps + 1]
        out_action[row:row + steps] = rec.action[:steps]
        out_reward[row:row + steps] = rec.reward[:steps]
        out_done[row:row + steps] = False
        out_done[row + steps - 1] = True
        row += steps + 1
    return out_obs, out_action, out_reward, out_done, row


class Replay:
    """Transitions (obs, per-charger action, learning reward, done, moves available after the step)."""

    def __init__(self, capacity: int, d_obs: int, k: int):
        self.capacity = capacity
        self.obs = np.zeros((capacity, d_obs))
        self.next = np.zeros((capacity, d_obs))
        self.act = np.zeros((capacity, k), dtype=np.int64)
        self.rew = np.zeros(capacity)
        self.done = np.zeros(capacity, dtype=bool)
        self.mask = np.zeros((capacity, k, 9), dtype=bool)
        self.mask_now = np.zeros((capacity, k, 9), dtype=bool)  # the moves available at the step
        self.label = np.zeros((capacity, k), dtype=np.int64)  # the demonstrator's move there
        self.size = 0
        self.head = 0

    def add(self, fa, obs, action, done, rows, n_ruavs):
        k = fa.n_chargers
        pow9 = 9 ** np.arange(k - 1, -1, -1)
        starts = np.flatnonzero(action[:rows] >= 0)  # rows that begin a transition
        m = starts.size
        idx = (self.head + np.arange(m)) % self.capacity
        nxt = obs[starts + 1]
        self.obs[idx] = obs[starts]
        self.next[idx] = nxt
        self.act[idx] = (action[starts][:, None] // pow9[None, :]) % 9
        self.rew[idx] = learning_reward(nxt, k, n_ruavs) * REWARD_SCALE
        self.done[idx] = done[starts]
        self.mask[idx] = dqn.next_masks(fa, nxt)
        self.label[idx], self.mask_now[idx] = labels_and_masks(fa, obs[starts])
        self.head = (self.head + m) % self.capacity
        self.size = min(self.capacity, self.size + m)
        return m


def spread_states(fa: ModelArrays, rng: np.random.Generator, obs: np.ndarray, count: int):
    """``count`` demonstration observations with the live chargers moved to random distinct cells, and the
    demonstrator's move and the available moves there: the demonstrator hovers almost every step
    (99 % on fleet-2x6), so its own episodes hold few states that teach where to fly (D)."""
    k = fa.n_chargers
    out = obs[rng.integers(obs.shape[0], size=count)].copy()
    live = out[:, 2:3 * k:3] > 0.5
    keys = rng.random((count, fa.n_cells))
    held = _obs_cells(fa, out, 0, k, 3)
    for j in range(k):  # a dropped charger keeps its cell: no live one may land there
        keys[np.flatnonzero(~live[:, j]), held[~live[:, j], j]] = 2.0
    cells = np.argsort(keys, axis=1)[:, :k]
    rows = (cells // fa.cols) / max(1, fa.rows - 1)
    cols = (cells % fa.cols) / max(1, fa.cols - 1)
    out[:, 0:3 * k:3] = np.where(live, rows, out[:, 0:3 * k:3])
    out[:, 1:3 * k:3] = np.where(live, cols, out[:, 1:3 * k:3])
    labels = np.empty((count, k), dtype=np.int64)
    masks = np.empty((count, k, 9), dtype=bool)
    for lo in range(0, count, 50_000):  # in chunks: the rule's temporaries are [chunk, K, 9]
        labels[lo:lo + 50_000], masks[lo:lo + 50_000] = labels_and_masks(fa, out[lo:lo + 50_000])
    return out, labels, masks


def labels_and_masks(fa: ModelArrays, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The demonstrator's moves and the moves the margin loss compares them with: those entering no other
    charger's cell, and the demonstrator's own (it may follow an earlier charger into the cell it leaves)."""
    labels = most_battery_first_actions(fa, obs)
    masks = dqn.next_masks(fa, obs)
    np.put_along_axis(masks, labels[:, :, None], True, axis=2)
    return labels, masks


def learning_reward(next_obs: np.ndarray, k: int, n_ruavs: int) -> np.ndarray:
    """(D) The share of rUAVs still flying after the step: summed over an episode it is the mean flying
    time in steps, the figure the learner is judged by (docs/model.md's reward counts harvested energy)."""
    return next_obs[:, 3 * k + 1:3 * k + 4 * n_ruavs:4].sum(axis=1) / n_ruavs


def train_dqfd(mission, seed: int = 0, episodes: int | None = None, progress: bool = False,
               hidden=HIDDEN) -> dqn.DQNResult:
    """DQfD on ``mission`` (module docstring); ``episodes`` of fine-tuning after the pretraining."""
    episodes = DEFAULT_EPISODES if episodes is None else episodes
    if episodes < 1:
        raise UserError(f"--episodes: expected a positive number of episodes, got {episodes}")
    fa = model_arrays(mission)
    k = fa.n_chargers
    n = fa.n_ruavs
    gamma = GAMMA
    ss = np.random.SeedSequence(int(seed), spawn_key=(STREAM_TRAIN,))
    s_init, s_env, s_batch, s_explore, s_eval, s_demo, s_spread = ss.spawn(7)
    sizes = [3 * k + 4 * n, *hidden, 9 * k]
    weights = dqn.init_weights(sizes, np.random.default_rng(s_init))
    target = [w.copy() for w in weights]
    opt = dqn.Adam(weights, LEARNING_RATE)
    env_rng = np.random.default_rng(s_env)
    batch_rng = np.random.default_rng(s_batch)
    explore_rng = np.random.default_rng(s_explore)
    eval_cond = dqn._episodes(fa, mission, np.random.default_rng(s_eval), EVAL_EPISODES)
    t_max = fa.max_steps()
    d_obs = sizes[0]
    t0 = time.perf_counter()
    demo = Replay(DEMO_EPISODES * (t_max + 1), d_obs, k)
    d_obs_rows, d_act, _, d_done, d_rows = demonstrations(fa, mission, np.random.default_rng(s_demo), DEMO_EPISODES,
                                                          DEMO_KIND)
    demo.add(fa, d_obs_rows, d_act, d_done, d_rows, n)
    del d_obs_rows
    sp_obs, sp_label, sp_mask = spread_states(fa, np.random.default_rng(s_spread), demo.obs[:demo.size], SPREAD_STATES)
    agent = Replay(BUFFER, d_obs, k)
    batches = dqn.EpisodeBatches(fa, mission)
    train_flying = np.zeros(episodes)
    env_steps = updates = 0

    def update(n_demo: int):
        """One gradient step on BATCH transitions (``n_demo`` of them demonstrations, the rest the learner's)
        and SPREAD_BATCH spread states (the margin loss only: they have no next state)."""
        nonlocal target, updates
        bd = batch_rng.integers(demo.size, size=n_demo)
        ba = batch_rng.integers(agent.size, size=BATCH - n_demo) if n_demo < BATCH else np.zeros(0, dtype=np.int64)
        bs = batch_rng.integers(sp_obs.shape[0], size=SPREAD_BATCH)
        o = np.concatenate([demo.obs[bd], agent.obs[ba], sp_obs[bs]])
        o2 = np.concatenate([demo.next[bd], agent.next[ba]])
        a = np.concatenate([demo.act[bd], agent.act[ba]])
        r = np.concatenate([demo.rew[bd], agent.rew[ba]])
        d = np.concatenate([demo.done[bd], agent.done[ba]])
        m2 = np.concatenate([demo.mask[bd], agent.mask[ba]])
        m_now = np.concatenate([demo.mask_now[bd], agent.mask_now[ba], sp_mask[bs]])
        lab = np.concatenate([demo.label[bd], agent.label[ba], sp_label[bs]])
        rows = BATCH + SPREAD_BATCH
        y = dqn.double_dqn_targets(weights, target, o2, m2, r, d, gamma, k)
        acts = dqn.forward_all(weights, o)
        q = acts[-1].reshape(rows, k, 9)
        q_sa = np.take_along_axis(q[:BATCH], a[:, :, None], axis=2)[:, :, 0]
        err = q_sa.sum(axis=1) - y
        g_err = np.clip(err, -1.0, 1.0) / BATCH  # Huber's derivative
        d_out = np.zeros((rows, k, 9))
        np.put_along_axis(d_out[:BATCH], a[:, :, None], g_err[:, None, None] * np.ones((BATCH, k, 1)), axis=2)
        # DQfD's large-margin loss towards the demonstrator's move, on every row (the learner's own states
        # too, labelled by the demonstrator's rule), per charger's head:
        # max_a [Q_k(o, a) + margin * (a != label)] - Q_k(o, label), over the moves available
        aug = q + MARGIN
        np.put_along_axis(aug, lab[:, :, None], np.take_along_axis(q, lab[:, :, None], axis=2), axis=2)
        a_star = np.where(m_now, aug, -np.inf).argmax(axis=2)
        g = np.zeros((rows, k, 9))
        w = MARGIN_WEIGHT / rows
        np.put_along_axis(g, a_star[:, :, None], w, axis=2)
        np.put_along_axis(g, lab[:, :, None], np.take_along_axis(g, lab[:, :, None], axis=2) - w, axis=2)
        d_out += g
        dqn.clipped_adam_step(opt, weights, dqn._grads(weights, acts, d_out.reshape(rows, 9 * k)))
        updates += 1
        if updates % TARGET_EVERY == 0:
            target = [w.copy() for w in weights]

    for _ in range(PRETRAIN_UPDATES):
        update(BATCH)
    pretrain_s = time.perf_counter() - t0
    demo_score = dqn.greedy_mean_flying_min(fa, None, *eval_cond, kind=DEMO_KIND)
    curve = dqn.GreedyCurve(fa, eval_cond, weights)
    pending = 0.0
    bar = dqn.progress_bar(progress, episodes, f"train {mission.name} (dqfd)")
    done_eps = 0
    next_eval = 0
    n_demo = round(BATCH * DEMO_SHARE)
    try:
        while done_eps < episodes:
            if done_eps >= next_eval:
                curve.evaluate(done_eps, weights)
                next_eval += EVAL_EVERY
            count = min(EPISODES_PER_COLLECT, episodes - done_eps)
            eps = EPS_START + (EPS_END - EPS_START) * min(1.0, done_eps / max(1.0, EPS_FRACTION * episodes))
            rows = batches.collect(weights, eps, count, env_rng, explore_rng)
            train_flying[done_eps:done_eps + count] = batches.flying_min[:count].mean(axis=1)
            done_eps += count
            m = agent.add(fa, batches.obs, batches.action, batches.done, rows, n)
            env_steps += m
            pending += m / STEPS_PER_UPDATE
            while pending >= 1.0 and agent.size >= BATCH:
                pending -= 1.0
                update(n_demo)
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
    meta = {"learner": "dqfd", "seed": int(seed), "episodes": int(episodes), "env_steps": int(env_steps),
            "updates": int(updates),
            "architecture": architecture_of(best_weights, k),
            "parameters": {"hidden": list(hidden), "learning_rate": LEARNING_RATE, "reward_scale": REWARD_SCALE,
                           "batch": BATCH, "grad_clip": dqn.GRAD_CLIP, "buffer": BUFFER, "target_every": TARGET_EVERY,
                           "eps_start": EPS_START, "eps_end": EPS_END, "eps_fraction": EPS_FRACTION,
                           "steps_per_update": STEPS_PER_UPDATE, "gamma": gamma,
                           "demonstrations": DEMO_NAME, "demo_episodes": DEMO_EPISODES,
                           "pretrain_updates": PRETRAIN_UPDATES, "margin": MARGIN, "margin_weight": MARGIN_WEIGHT,
                           "demo_share": DEMO_SHARE, "spread_states": SPREAD_STATES,
                           "spread_batch": SPREAD_BATCH, "reward": "share of rUAVs flying after the step",
                           "eval_every": EVAL_EVERY, "eval_episodes": EVAL_EPISODES},
            "demonstrator_greedy_mean_flying_time_min": float(demo_score),
            "final_greedy_mean_flying_time_min": float(best_score),
            "trainer": "sim.learn.dqfd (numpy; episodes by sim.engine.kernels)"}
    # (the wall-clock times stay out of the file's metadata: the same seed then gives the same contents)
    res = dqn.DQNResult(net, np.array(curve.x), np.array(curve.y), train_flying, env_steps, updates, seconds, meta)
    res.pretrain_seconds = pretrain_s
    return res
