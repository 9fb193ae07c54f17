"""Tabular Q-learning written plainly: the readable twin of the compiled ``train_one_kernel``.

docs/model.md's Q-learning over the plain-Python model (``sim.model.reference``), one episode after
another: epsilon-greedy over the available moves, the update
``Q(s, a) <- (1 - lr) Q(s, a) + lr (r + gamma max_a' Q(s', a'))`` (no bootstrap on the last step) with
the protocol's learning rate for the pair's visit count. It draws the compiled kernel's random numbers
in the kernel's order (batteries, start cell, then per step the exploration test and an exploring
move), so for the same protocol and seed it gives the same Q-table to the last bit
(tests/test_train_qlearning.py). It is a reference, some thousand times slower than the kernel.
"""

from __future__ import annotations

import numpy as np

from companion.core import grid
from sim.learn.qlearning import STREAM_TRAIN, Protocol, stream
from sim.model import reference as model


def _pick(u: float, k: int) -> int:
    """One of ``k`` choices from a uniform draw (the kernel's rule)."""
    return min(int(u * k), k - 1)


def q_learning(mission, proto: Protocol, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(Q-table [states, 9], each episode's mean flying time in min) of ``proto`` on a one-charger mission."""
    m = model.model_arrays(mission)
    q = np.zeros((m.n_states, 9))
    visits = np.zeros((m.n_states, 9), dtype=np.int64)
    eps, alpha = proto.eps_schedule(), proto.alpha_table()
    rng = stream(seed, STREAM_TRAIN)
    flying = np.empty(proto.episodes)
    for k in range(proto.episodes):
        battery = [m.init_lo_wh + (m.init_hi_wh - m.init_lo_wh) * rng.random() for _ in range(m.n_ruavs)]
        st = model.initial_state(m, battery, _pick(rng.random(), m.n_cells))
        s = model.observe(m, st)
        while not st.done:
            mask = model.available(m, st.cell)
            e = eps[k]
            if e >= 1.0 or (e > 0.0 and rng.random() < e):
                acts = np.flatnonzero(mask)
                a = int(acts[_pick(rng.random(), acts.size)])
            else:
                a = grid.greedy_action(q[s], mask)
            r = model.step(m, st, a)
            s2 = model.observe(m, st)
            target = r.reward if r.done else r.reward + proto.gamma * q[s2][model.available(m, st.cell) > 0].max()
            lr = alpha[min(visits[s, a], alpha.size - 1)]
            q[s, a] = (1.0 - lr) * q[s, a] + lr * target
            visits[s, a] += 1
            s = s2
        flying[k] = np.mean(st.flying_time_s) / 60.0
    return q, flying
