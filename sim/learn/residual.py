"""Residual DQN for fleets: a network that learns when to leave most-battery-first's move.

Why: most-battery-first is hard to beat on static fleets and the plain DQN (``sim.learn.dqn``) and
DQfD (``sim.learn.dqfd``) stayed below it (docs/fleets.md). Here (D, every choice is the project's)
the policy is most-battery-first plus a learned correction, as in residual policy learning:

    Q_k(o, a) = N_k(o, m(o), a) + prior_bonus * [a == m_k(o)]

where ``m_k(o)`` is most-battery-first's move of charger k (``companion.core.network_policy.
most_battery_first_moves``, a function of the observation) and ``N`` an MLP (ReLU, ``hidden``) from
the fleet-v2 observation (docs/model.md's, then where each rUAV will be during the coming step:
a path rUAV's next cell) and the moves ``m(o)`` one-hot to 9 values per charger, summed over the
chargers (value decomposition, as ``sim.learn.deep_q``). The network sees ``m(o)`` because it must
learn values that undo the bonus at that move: a sharp function of the batteries that an MLP of the
raw observation hardly draws (with it, mobile-5x5's correction came in half the episodes).
The network's last layer starts at zero, so the untrained policy *is* most-battery-first; a charger
leaves its move only where the learned values say another is worth more than ``prior_bonus``. The
joint move is chosen charger by charger under the joint-move rule; the engine's compiled twin flies
it (``KIND_NETWORK`` with the bonus after the weights).

The reward (D) is the step's harvested energy in units of one charger's step over an rUAV
(``pair_w`` overhead x T): with the batteries always draining (every mission's summed power is
below the consumption) an rUAV's flying time is ``(B0 - reserve + harvest) / Pc``, so the episode's
total harvest *is* the mean flying time the policies are judged by, step by step and undiscounted.
Then ``sim.learn.deep_q``'s loop with ``gamma`` 0.8 (the moves it can improve pay off within a few
steps: a path rUAV's next cell). Its first greedy evaluation is before any training, and a later one
is kept only if its paired gain over that start, on the evaluation episodes, is beyond ``keep_se``
(3) standard errors: otherwise the kept policy is most-battery-first itself, never worse than it.
"""

from __future__ import annotations

import numpy as np

from companion.core.errors import UserError
from companion.core.network_policy import (
    input_size,
    most_battery_first_moves,
    moves_onehot,
    with_prior_moves,
)
from sim.learn.deep_q import DQNConfig, DQNResult, Learner, train
from sim.model.reference import ModelArrays

DEFAULTS = DQNConfig(episodes=800, hidden=(128, 128), gamma=0.8, reward_scale=1.0, learning_rate=1e-3,
                     grad_clip=10.0, batch=256, buffer=200_000, target_every=500, eps_start=0.2, eps_end=0.02,
                     eps_fraction=0.6, episodes_per_collect=8, steps_per_update=8, eval_every=50, eval_episodes=300,
                     prior_bonus=1.0, keep_se=3.0)


def prior_moves(fa: ModelArrays, obs: np.ndarray) -> np.ndarray:
    """int [m, K]: most-battery-first's move of each charger from each observation."""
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


class Residual(Learner):
    name = "residual"
    defaults = DEFAULTS
    observation = "fleet-v2"
    trainer = "sim.learn.residual (numpy; episodes by sim.engine.kernels.collect_kernel)"
    parameters = ("hidden", ("prior", "most-battery-first"), "prior_bonus", "gamma",
                  ("reward", "harvest per charger-step overhead"), "learning_rate", "batch", "grad_clip", "buffer",
                  "target_every", "eps_start", "eps_end", "eps_fraction", "steps_per_update", "eval_every",
                  "eval_episodes")

    def check(self, mission, cfg):
        if mission.reward.mu <= 0.0:
            raise UserError(f"{mission.source}: reward.mu must be positive for the residual learner (its reward "
                            f"is the harvested energy, read back from the mission's reward), got {mission.reward.mu}")
        if cfg.prior_bonus <= 0.0:
            raise UserError(f"--prior-bonus: expected a positive bonus for the residual learner, got "
                            f"{cfg.prior_bonus}")

    def prior_bonus(self, cfg):
        return cfg.prior_bonus

    def layer_sizes(self, fa, cfg):
        return [input_size(fa.n_chargers, fa.n_ruavs, self.observation, True), *cfg.hidden, 9 * fa.n_chargers]

    def initial_weights(self, sizes, rng):
        weights = super().initial_weights(sizes, rng)
        weights[-2][:] = 0.0  # the last layer at zero: the untrained policy is most-battery-first
        return weights

    def columns(self, fa):
        k = fa.n_chargers
        # most-battery-first's moves before the step and after it
        return {"prior": ((k,), np.int64), "prior_next": ((k,), np.int64)}

    def reward(self, fa, mission, obs, next_obs, reward):
        return step_harvest_units(fa, mission, obs, next_obs, reward)

    def store(self, fa, obs, next_obs):
        return {"prior": prior_moves(fa, obs), "prior_next": prior_moves(fa, next_obs)}

    def inputs(self, batch, which):
        n_obs = batch[which].shape[1]
        return with_prior_moves(batch[which], n_obs, batch["prior" if which == "obs" else "prior_next"])

    def bonus(self, batch, which, cfg):
        return cfg.prior_bonus * moves_onehot(batch["prior" if which == "obs" else "prior_next"])

    def scores(self, curve):
        return {"prior_greedy_mean_flying_time_min": float(curve.y[0])}

    def summary(self, curve):
        return {"kept_evaluation_episode": int(curve.x[curve.best_index])}


def train_residual(mission, seed: int = 0, episodes: int | None = None, progress: bool = False,
                   config: DQNConfig | None = None) -> DQNResult:
    return train(mission, Residual(), config or DEFAULTS, seed, episodes, progress)

