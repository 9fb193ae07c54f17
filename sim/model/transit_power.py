"""The mean harvest power over a step that starts with a hop between cells (docs/model.md, "Transit", (D)).

The model's charger is over its new cell for the whole step; a real one takes seconds to get there.
With a mission's ``transit`` term, a step that starts in cell a with a move to cell b gives rUAV i

    Pr_step[a, action, i] = ((T - lost_s) * P[b, i] + kept_s * P[a, i]) / T

(``lost_s``, ``kept_s`` of the hop's kind: orthogonal or diagonal), ``P`` the model's power table
(the expectation over the hover error, if any); hovering gives ``P[a, i]``. The step's dynamics then
run as ever on that mean power.
"""

from __future__ import annotations

import numpy as np

from companion.core import grid


def step_power_table(mission, harvest_w: np.ndarray, next_cell: np.ndarray) -> np.ndarray | None:
    """float64 [cells, 9, n_ruavs] (0 where an action is unavailable), or None without a transit term."""
    tr = mission.transit
    if tr is None:
        return None
    cells, n = harvest_w.shape
    out = np.zeros((cells, grid.N_ACTIONS, n))
    t = mission.step_s
    for a in range(cells):
        for action, (dr, dc) in enumerate(grid.ACTION_DELTAS):
            b = int(next_cell[a, action])
            if b < 0:
                continue
            if dr == 0 and dc == 0:
                out[a, action] = harvest_w[a]
                continue
            kind = "diagonal" if dr != 0 and dc != 0 else "orthogonal"
            lost, kept = getattr(tr, f"{kind}_lost_s"), getattr(tr, f"{kind}_kept_s")
            out[a, action] = ((t - lost) * harvest_w[b] + kept * harvest_w[a]) / t
    return out
