"""Residual DQN for fleets: a network that learns when to leave most-battery-first's move.

Why: most-battery-first is hard to beat on static fleets and the plain DQN (``sim.learn.dqn``) and
DQfD (``sim.learn.dqfd``) stayed below it (docs/fleets.md). Here (D, every choice is the project's)
the policy is most-battery-first plus a learned correction, as in residual policy learning:

    Q_k(o, a) = N_k(o, m(o), a) + PRIOR_BONUS * [a == m_k(o)]

where ``m_k(o)`` is most-battery-first's move of charger k (``companion.core.network_policy.
most_battery_first_moves``, a function of the observation) and ``N`` an MLP (ReLU, ``HIDDEN``) from
the fleet-v2 observation (docs/model.md's, then where each rUAV will be during the coming step:
a path rUAV's next cell) and the moves ``m(o)`` one-hot to 9 values per charger, summed over the
chargers (value decomposition, as ``sim.learn.dqn``). The network sees ``m(o)`` because it must
learn values that undo the bonus at that move: a sharp function of the batteries that an MLP of the
raw observation hardly draws (with it, mobile-5x5's correction came in half the episodes).
The network's last layer starts at zero, so the untrained policy *is* most-battery-first; a charger
leaves its move only where the learned values say another is worth more than ``PRIOR_BONUS``. The
joint move is chosen charger by charger under the joint-move rule; the engine's compiled twin flies
it (``KIND_NETWORK`` with the bonus after the weights).

The reward (D) is the step's harvested energy in units of one charger's step over an rUAV
(``pair_w`` overhead x T): with the batteries always draining (every mission's summed power is
below the consumption) an rUAV's flying time is ``(B0 - reserve + harvest) / Pc``, so the episode's
total harvest *is* the mean flying time the policies are judged by, step by step and undiscounted.
Then double-DQN targets with ``GAMMA`` (the moves it can improve pay off within a few steps: a
path rUAV's next cell), Huber loss, Adam with the global gradient norm clipped,
a target network every ``TARGET_EVERY`` updates, epsilon-greedy episodes (``EPS_START`` ->
``EPS_END``) collected in batches by the compiled engine. Every ``EVAL_EVERY`` episodes the greedy
policy flies ``EVAL_EPISODES`` fixed training-stream episodes, and the best evaluation is kept; the
first is before any training, so the kept policy is never worse there than most-battery-first.
Seeded: one SeedSequence for the weights, the episodes, the exploration, the minibatches and the
evaluation episodes; the same seed gives the same network on this machine.
"""

from __future__ import annotations

import time

import numpy as np

from companion.core.errors import UserError
from companion.core.network_policy import (
    NetworkPolicy,
    architecture_of,
    input_size,
    most_battery_first_moves,
    moves_onehot,
    observation_size,
    with_prior_moves,
)
from sim.learn import dqn
from sim.learn.qlearning import STREAM_TRAIN
from sim.model.reference import ModelArrays, model_arrays

HIDDEN = (128, 128)
PRIOR_BONUS = 1.0  # in reward units: one charger-step of harvest over an rUAV
GAMMA = 0.8
LEARNING_RATE = 1e-3
BATCH = 256
BUFFER = 200_000
TARGET_EVERY = 500
EPS_START = 0.2
EPS_END = 0.02
EPS_FRACTION = 0.6
STEPS_PER_UPDATE = 8  # env steps collected per gradient step
EVAL_EVERY = 50
EVAL_EPISODES = 300
DEFAULT_EPISODES = 800


def _prior(fa: ModelArrays, obs: np.ndarray) -> np.ndarray:
    return most_battery_first_moves(fa.rows, fa.cols, fa.next_cell, fa.n_chargers, fa.n_ruavs, obs)


def step_harvest_units(fa: ModelArrays, mission, obs, next_obs, reward) -> np.ndarray:
    """The step's harvest (Wh) in units of one charger-step overhead, recovered from the mission's
    reward ``mu * harvest + nu * (rUAVs that left)``; who left is read from the live flags."""
    k, n = fa.n_chargers, fa.n_ruavs
    live = obs[:, 3 * k + 1:3 * k + 4 * n:4] > 0.5
    live2 = next_obs[:, 3 * k + 1:3 * k + 4 * n:4] > 0.5
    left = (live & ~live2).sum(axis=1)
    harvest_wh = (reward - mission.reward.nu * left) / mission.reward.mu
    unit_wh = float(fa.pair_w.max()) * fa.step_s / 3600.0
    return harvest_wh / unit_wh


def train_residual(mission, seed: int = 0, episodes: int | None = None, progress: bool = False,
                   hidden=HIDDEN, prior_bonus: float = PRIOR_BONUS, gamma: float = GAMMA) -> dqn.DQNResult:
    episodes = DEFAULT_EPISODES if episodes is None else episodes
    if episodes < 1:
        raise UserError(f"--episodes: expected a positive number of episodes, got {episodes}")
    if mission.reward.mu <= 0.0:
        raise UserError(f"{mission.source}: reward.mu must be positive for the residual learner (its reward is "
                        f"the harvested energy, read back from the mission's reward), got {mission.reward.mu}")
    fa = model_arrays(mission)
    k = fa.n_chargers
    n_obs = observation_size(k, fa.n_ruavs, "fleet-v2")
    ss = np.random.SeedSequence(int(seed), spawn_key=(STREAM_TRAIN,))
    s_init, s_env, s_batch, s_explore, s_eval = ss.spawn(5)
    sizes = [input_size(k, fa.n_ruavs, "fleet-v2", True), *hidden, 9 * k]
    weights = dqn.init_weights(sizes, np.random.default_rng(s_init))
    weights[-2][:] = 0.0  # the last layer at zero: the untrained policy is most-battery-first
    target = [w.copy() for w in weights]
    opt = dqn.Adam(weights, LEARNING_RATE)
    env_rng = np.random.default_rng(s_env)
    batch_rng = np.random.default_rng(s_batch)
    explore_rng = np.random.default_rng(s_explore)
    eval_cond = dqn._episodes(fa, mission, np.random.default_rng(s_eval), EVAL_EPISODES)
    buf_obs = np.zeros((BUFFER, n_obs))
    buf_next = np.zeros((BUFFER, n_obs))
    buf_act = np.zeros((BUFFER, k), dtype=np.int64)
    buf_prior = np.zeros((BUFFER, k), dtype=np.int64)  # most-battery-first's moves before the step
    buf_prior2 = np.zeros((BUFFER, k), dtype=np.int64)  # and after it
    buf_rew = np.zeros(BUFFER)
    buf_done = np.zeros(BUFFER, dtype=bool)
    buf_mask = np.zeros((BUFFER, k, 9), dtype=bool)
    size = head = 0
    batches = dqn.EpisodeBatches(fa, mission, n_obs)
    pow9 = 9 ** np.arange(k - 1, -1, -1)
    train_flying = np.zeros(episodes)
    curve = dqn.GreedyCurve(fa, eval_cond, weights, prior_bonus)
    env_steps = updates = 0
    pending = 0.0
    t0 = time.perf_counter()
    bar = dqn.progress_bar(progress, episodes, f"train {mission.name} (residual)")
    done_eps = next_eval = 0
    try:
        while done_eps < episodes:
            if done_eps >= next_eval:
                curve.evaluate(done_eps, weights)
                next_eval += EVAL_EVERY
            count = min(dqn.EPISODES_PER_COLLECT, episodes - done_eps)
            eps = max(EPS_END, EPS_START - (EPS_START - EPS_END) * done_eps / max(1.0, EPS_FRACTION * episodes))
            rows = batches.collect(weights, eps, count, env_rng, explore_rng, prior_bonus)
            train_flying[done_eps:done_eps + count] = batches.flying_min[:count].mean(axis=1)
            done_eps += count
            starts = np.flatnonzero(batches.action[:rows] >= 0)
            m = starts.size
            env_steps += m
            o, o2 = batches.obs[starts], batches.obs[starts + 1]
            idx = (head + np.arange(m)) % BUFFER
            buf_obs[idx] = o
            buf_next[idx] = o2
            buf_act[idx] = (batches.action[starts][:, None] // pow9[None, :]) % 9
            buf_prior[idx] = _prior(fa, o)
            buf_prior2[idx] = _prior(fa, o2)
            buf_rew[idx] = step_harvest_units(fa, mission, o, o2, batches.reward[starts])
            buf_done[idx] = batches.done[starts]
            buf_mask[idx] = dqn.next_masks(fa, o2)
            head = (head + m) % BUFFER
            size = min(BUFFER, size + m)
            pending += m / STEPS_PER_UPDATE
            while pending >= 1.0 and size >= BATCH:
                pending -= 1.0
                b = batch_rng.integers(size, size=BATCH)
                a, r, d = buf_act[b], buf_rew[b], buf_done[b]
                bonus2 = prior_bonus * moves_onehot(buf_prior2[b])
                x2 = with_prior_moves(buf_next[b], n_obs, buf_prior2[b])
                q2_online = dqn.forward_all(weights, x2)[-1].reshape(BATCH, k, 9) + bonus2
                q2_target = dqn.forward_all(target, x2)[-1].reshape(BATCH, k, 9) + bonus2
                a2 = np.where(buf_mask[b], q2_online, -np.inf).argmax(axis=2)
                nxt = np.take_along_axis(q2_target, a2[:, :, None], axis=2)[:, :, 0].sum(axis=1)
                y = r + gamma * np.where(d, 0.0, nxt)
                acts = dqn.forward_all(weights, with_prior_moves(buf_obs[b], n_obs, buf_prior[b]))
                q = acts[-1].reshape(BATCH, k, 9) + prior_bonus * moves_onehot(buf_prior[b])
                err = np.take_along_axis(q, a[:, :, None], axis=2)[:, :, 0].sum(axis=1) - y
                g_err = np.clip(err, -1.0, 1.0) / BATCH  # Huber's derivative
                d_out = np.zeros((BATCH, k, 9))
                np.put_along_axis(d_out, a[:, :, None], g_err[:, None, None] * np.ones((BATCH, k, 1)), axis=2)
                dqn.clipped_adam_step(opt, weights, dqn._grads(weights, acts, d_out.reshape(BATCH, 9 * k)))
                updates += 1
                if updates % TARGET_EVERY == 0:
                    target = [w.copy() for w in weights]
            if bar is not None:
                bar.update(count)
                bar.set_postfix_str(f"greedy {curve.y[-1]:.3f} min (best {curve.best_score:.3f}), eps {eps:.2f}",
                                    refresh=False)
    finally:
        if bar is not None:
            bar.close()
    curve.evaluate(done_eps, weights)
    seconds = time.perf_counter() - t0
    arch = architecture_of(curve.best_weights, k, "fleet-v2", prior_bonus)
    net = NetworkPolicy(tuple(curve.best_weights), k, {"architecture": arch})
    meta = {"learner": "residual", "seed": int(seed), "episodes": int(episodes), "env_steps": int(env_steps),
            "updates": int(updates),  # no wall time: the same seed writes the same file
            "architecture": arch,
            "parameters": {"hidden": list(hidden), "prior": "most-battery-first", "prior_bonus": prior_bonus,
                           "gamma": gamma, "reward": "harvest per charger-step overhead",
                           "learning_rate": LEARNING_RATE, "batch": BATCH, "grad_clip": dqn.GRAD_CLIP,
                           "buffer": BUFFER, "target_every": TARGET_EVERY, "eps_start": EPS_START,
                           "eps_end": EPS_END, "eps_fraction": EPS_FRACTION,
                           "steps_per_update": STEPS_PER_UPDATE, "eval_every": EVAL_EVERY,
                           "eval_episodes": EVAL_EPISODES},
            "prior_greedy_mean_flying_time_min": float(curve.y[0]),
            "final_greedy_mean_flying_time_min": float(curve.best_score),
            "kept_evaluation_episode": int(curve.x[int(np.argmax(curve.y))]),
            "trainer": "sim.learn.residual (numpy; episodes by sim.engine.kernels.collect_kernel)"}
    return dqn.DQNResult(net, np.array(curve.x), np.array(curve.y), train_flying, env_steps, updates, seconds, meta)
