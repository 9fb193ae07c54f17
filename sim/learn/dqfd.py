"""DQfD for fleets (deep Q-learning from demonstrations): ``sim.learn.deep_q``'s loop taught by a baseline.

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
First ``pretrain_updates`` steps on the demonstrations and spread states, then the learner's own
episodes (epsilon-greedy, ``eps_start`` -> ``eps_end``) with a share ``demo_share`` of
demonstrations in every batch.
"""

from __future__ import annotations

import numpy as np

from companion.core import network_policy
from sim.engine import kernels as fe
from sim.learn.deep_q import (
    DQNConfig,
    DQNResult,
    Learner,
    Replay,
    Run,
    greedy_mean_flying_min,
    next_masks,
    obs_cells,
    replay_columns,
    train,
    training_episodes,
    transitions,
)
from sim.model.reference import ModelArrays

GAMMA = 0.99
DEFAULTS = DQNConfig(episodes=100, hidden=(128, 128), gamma=GAMMA, reward_scale=1.0 - GAMMA, learning_rate=1e-3,
                     grad_clip=10.0, batch=256, buffer=200_000, target_every=1000, eps_start=0.1, eps_end=0.01,
                     eps_fraction=0.6, episodes_per_collect=8, steps_per_update=8, eval_every=100, eval_episodes=200,
                     demo_episodes=200, pretrain_updates=30000, margin=0.05, margin_weight=1.0, demo_share=0.25,
                     spread_states=200_000, spread_batch=256)
DEMO_KIND = fe.KIND_MOST_FIRST
DEMO_NAME = "most-battery-first"


def most_battery_first_actions(fa: ModelArrays, obs: np.ndarray) -> np.ndarray:
    """int [m, K]: the move most-battery-first takes from each observation
    (``companion.core.network_policy.most_battery_first_moves``): the demonstrator's label for any state."""
    return network_policy.most_battery_first_moves(fa.rows, fa.cols, fa.next_cell, fa.n_chargers, fa.n_ruavs, obs)


def demonstrations(fa: ModelArrays, mission, rng: np.random.Generator, count: int, kind: int):
    """``count`` episodes of a baseline (``kind``), recorded as ``collect_kernel`` records a network's:
    (obs rows, joint actions, rewards, done flags, rows used)."""
    battery, cells, keys = training_episodes(fa, mission, rng, count)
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


def spread_states(fa: ModelArrays, rng: np.random.Generator, obs: np.ndarray, count: int):
    """``count`` demonstration observations with the live chargers moved to random distinct cells, and the
    demonstrator's move and the available moves there: the demonstrator hovers almost every step
    (99 % on fleet-2x6), so its own episodes hold few states that teach where to fly (D)."""
    k = fa.n_chargers
    out = obs[rng.integers(obs.shape[0], size=count)].copy()
    live = out[:, 2:3 * k:3] > 0.5
    keys = rng.random((count, fa.n_cells))
    held = obs_cells(fa, out, 0, k, 3)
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
    masks = next_masks(fa, obs)
    np.put_along_axis(masks, labels[:, :, None], True, axis=2)
    return labels, masks


def learning_reward(next_obs: np.ndarray, k: int, n_ruavs: int) -> np.ndarray:
    """(D) The share of rUAVs still flying after the step: summed over an episode it is the mean flying
    time in steps, the figure the learner is judged by (docs/model.md's reward counts harvested energy)."""
    return next_obs[:, 3 * k + 1:3 * k + 4 * n_ruavs:4].sum(axis=1) / n_ruavs


class DQfD(Learner):
    name = "dqfd"
    defaults = DEFAULTS
    trainer = "sim.learn.dqfd (numpy; episodes by sim.engine.kernels)"
    parameters = ("hidden", "learning_rate", "reward_scale", "batch", "grad_clip", "buffer", "target_every",
                  "eps_start", "eps_end", "eps_fraction", "steps_per_update", "gamma", ("demonstrations", DEMO_NAME),
                  "demo_episodes", "pretrain_updates", "margin", "margin_weight", "demo_share", "spread_states",
                  "spread_batch", ("reward", "share of rUAVs flying after the step"), "eval_every", "eval_episodes")

    def gamma(self, mission, cfg):
        return GAMMA if cfg.gamma is None else cfg.gamma

    def columns(self, fa):
        k = fa.n_chargers
        return {"mask_now": ((k, 9), np.bool_),  # the moves available at the step
                "label": ((k,), np.int64)}  # the demonstrator's move there

    def reward(self, fa, mission, obs, next_obs, reward):
        return learning_reward(next_obs, fa.n_chargers, fa.n_ruavs)

    def store(self, fa, obs, next_obs):
        label, mask_now = labels_and_masks(fa, obs)
        return {"label": label, "mask_now": mask_now}

    def prepare(self, run: Run) -> None:
        """The demonstrations, the spread states, then ``pretrain_updates`` steps on them alone."""
        fa, cfg = run.fa, run.cfg
        obs, act, reward, done, rows = demonstrations(fa, run.mission, np.random.default_rng(run.streams["demo"]),
                                                      cfg.demo_episodes, DEMO_KIND)
        self.demo = Replay(cfg.demo_episodes * (fa.max_steps() + 1), replay_columns(self, fa, obs.shape[1]))
        self.demo.add(transitions(self, fa, run.mission, cfg.reward_scale, obs, act, reward, done, rows))
        del obs
        self.spread = spread_states(fa, np.random.default_rng(run.streams["spread"]),
                                    self.demo.data["obs"][:self.demo.size], cfg.spread_states)
        self.n_demo = cfg.batch
        for _ in range(cfg.pretrain_updates):
            run.update(self.sample(run, None))
        self.n_demo = round(cfg.batch * cfg.demo_share)
        cond = training_episodes(fa, run.mission, np.random.default_rng(run.streams["eval"]), cfg.eval_episodes)
        self.demo_score = greedy_mean_flying_min(fa, None, *cond, kind=DEMO_KIND)

    def sample(self, run: Run, replay: Replay | None) -> dict:
        """``batch`` transitions (``n_demo`` of them demonstrations, the rest the learner's), then
        ``spread_batch`` spread states (the margin loss only: they have no next state)."""
        rng, cfg = run.batch_rng, run.cfg
        bd = rng.integers(self.demo.size, size=self.n_demo)
        ba = rng.integers(replay.size, size=cfg.batch - self.n_demo) if self.n_demo < cfg.batch \
            else np.zeros(0, dtype=np.int64)
        bs = rng.integers(self.spread[0].shape[0], size=cfg.spread_batch)
        demo = self.demo.rows(bd)
        agent = replay.rows(ba) if replay is not None else {name: col[:0] for name, col in demo.items()}
        batch = {name: np.concatenate([demo[name], agent[name]]) for name in demo}
        sp_obs, sp_label, sp_mask = self.spread
        batch["obs"] = np.concatenate([batch["obs"], sp_obs[bs]])
        batch["label"] = np.concatenate([batch["label"], sp_label[bs]])
        batch["mask_now"] = np.concatenate([batch["mask_now"], sp_mask[bs]])
        return batch

    def extra_gradient(self, q, batch, cfg):
        """DQfD's large-margin loss towards the demonstrator's move, on every row (the learner's own states
        too, labelled by the demonstrator's rule), per charger's head:
        max_a [Q_k(o, a) + margin * (a != label)] - Q_k(o, label), over the moves available."""
        lab = batch["label"][:, :, None]
        aug = q + cfg.margin
        np.put_along_axis(aug, lab, np.take_along_axis(q, lab, axis=2), axis=2)
        a_star = np.where(batch["mask_now"], aug, -np.inf).argmax(axis=2)
        g = np.zeros(q.shape)
        w = cfg.margin_weight / q.shape[0]
        np.put_along_axis(g, a_star[:, :, None], w, axis=2)
        np.put_along_axis(g, lab, np.take_along_axis(g, lab, axis=2) - w, axis=2)
        return g

    def scores(self, curve):
        return {"demonstrator_greedy_mean_flying_time_min": float(self.demo_score)}


def train_dqfd(mission, seed: int = 0, episodes: int | None = None, progress: bool = False,
               config: DQNConfig | None = None) -> DQNResult:
    """DQfD on ``mission`` (module docstring); ``episodes`` of fine-tuning after the pretraining."""
    return train(mission, DQfD(), config or DEFAULTS, seed, episodes, progress)
