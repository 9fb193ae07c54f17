"""The plain DQN for fleets: ``sim.learn.deep_q``'s loop with the mission's own reward.

An MLP (ReLU, two hidden layers of 128) from docs/model.md's fleet observation (fleet-v1) to 9
values per charger, trained on the mission's reward times ``reward_scale`` with the mission's
``qlearning.gamma``; epsilon from 1 to ``eps_end``. Every choice is the project's (D); the loop,
the targets and the evaluation are ``sim.learn.deep_q``'s.
"""

from __future__ import annotations

from sim.learn.deep_q import DQNConfig, DQNResult, Learner, train

DEFAULTS = DQNConfig(episodes=3000, hidden=(128, 128), gamma=None, reward_scale=0.1, learning_rate=1e-4,
                     grad_clip=10.0, batch=256, buffer=200_000, target_every=1000, eps_start=1.0, eps_end=0.05,
                     eps_fraction=0.6, episodes_per_collect=8, steps_per_update=8, eval_every=200, eval_episodes=200)


class DQN(Learner):
    defaults = DEFAULTS


def train_dqn(mission, seed: int = 0, episodes: int | None = None, progress: bool = False,
              config: DQNConfig | None = None) -> DQNResult:
    return train(mission, DQN(), config or DEFAULTS, seed, episodes, progress)
