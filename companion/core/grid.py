"""Grid, action table, battery levels and state encoding: the one definition of each rule.

Every user (trainer, evaluator, Gymnasium env, companion) calls these functions or the arrays
they build; nothing else re-derives them. See docs/model.md, "World", "Observation and state".
"""

from __future__ import annotations

import numpy as np

N_ACTIONS = 9
HOVER = 4



def action_of(dr: int, dc: int) -> int:
    """The action moving (dr, dc), each in {-1, 0, 1}: a = 3*(dr+1) + (dc+1); row = north, col = east.
    (Plain arithmetic, so the numba engine compiles this very function.)"""
    return 3 * (dr + 1) + (dc + 1)


ACTION_DELTAS: tuple[tuple[int, int], ...] = tuple(
    sorted(((dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1)), key=lambda d: action_of(*d)))
ACTION_NAMES: tuple[str, ...] = ("SW", "S", "SE", "W", "hover", "E", "NW", "N", "NE")
if ACTION_DELTAS[HOVER] != (0, 0) or len(ACTION_DELTAS) != N_ACTIONS:  # an import-time check, also under -O
    raise RuntimeError("the action table does not match action_of")


def cell_index(row: int, col: int, cols: int) -> int:
    """Cell (row, col) -> k = row*cols + col (plain arithmetic: the numba engine compiles it too)."""
    return row * cols + col


def centre_cell(rows: int, cols: int) -> int:
    """The grid's centre cell (the static baseline's), rounding towards the north-east on even sides."""
    return cell_index(rows // 2, cols // 2, cols)


def cell_rowcol(cell: int, cols: int) -> tuple[int, int]:
    return divmod(int(cell), cols)


def cell_centre_ne(cell: int, cols: int, cell_size_m: float) -> tuple[float, float]:
    """(north, east) of a cell centre in metres, origin at the grid's south-west corner."""
    r, c = cell_rowcol(cell, cols)
    return (r + 0.5) * cell_size_m, (c + 0.5) * cell_size_m


def apply_action(cell: int, action: int, rows: int, cols: int) -> int:
    """Cell reached by taking ``action`` in ``cell``; raises ValueError if it leaves the grid."""
    r, c = cell_rowcol(cell, cols)
    dr, dc = ACTION_DELTAS[action]
    nr, nc = r + dr, c + dc
    if not (0 <= nr < rows and 0 <= nc < cols):
        raise ValueError(f"action {action} ({ACTION_NAMES[action]}) leaves the grid from cell {cell}")
    return cell_index(nr, nc, cols)


def transition_table(rows: int, cols: int) -> np.ndarray:
    """int64 [cells, 9]: the next cell for each action, -1 where the action is unavailable."""
    table = np.full((rows * cols, N_ACTIONS), -1, dtype=np.int64)
    for cell in range(rows * cols):
        r, c = divmod(cell, cols)
        for a, (dr, dc) in enumerate(ACTION_DELTAS):
            if 0 <= r + dr < rows and 0 <= c + dc < cols:
                table[cell, a] = cell_index(r + dr, c + dc, cols)
    return table


def action_mask(cell: int, rows: int, cols: int) -> np.ndarray:
    """int8 [9]: 1 where the action is available in ``cell``."""
    return (transition_table(rows, cols)[cell] >= 0).astype(np.int8)


def battery_level(battery_wh: float, capacity_wh: float, levels: int, live: bool = True) -> int:
    """Observed level l = min(levels-1, floor(B / (capacity/levels))); 0 for an rUAV that has left."""
    if not live:
        return 0
    return int(min(levels - 1, max(0, np.floor(battery_wh / (capacity_wh / levels)))))


def n_states(n_cells: int, n_ruavs: int, levels: int) -> int:
    return n_cells * levels**n_ruavs


def state_index(cell: int, ruav_levels, levels: int) -> int:
    """s = cell * levels^n + sum_i l_i * levels^(n-1-i), rUAVs in config order."""
    s = int(cell)
    for lvl in ruav_levels:
        s = s * levels + int(lvl)
    return s


def decode_state(state: int, n_ruavs: int, levels: int) -> tuple[int, list[int]]:
    """Inverse of ``state_index``: (cell, levels in config order)."""
    lv = []
    s = int(state)
    for _ in range(n_ruavs):
        s, l_i = divmod(s, levels)
        lv.append(l_i)
    return s, lv[::-1]


def greedy_action(q_row: np.ndarray, mask: np.ndarray) -> int:
    """Argmax of Q over available actions; ties go to hover when available, else the lowest index."""
    q = np.where(np.asarray(mask) > 0, np.asarray(q_row, dtype=np.float64), -np.inf)
    best = q.max()
    if mask[HOVER] and q[HOVER] == best:
        return HOVER
    return int(np.flatnonzero(q == best)[0])


# ---------------------------------------------------------------- deployment mapping (MAVLink)


def cell_setpoint_ned(mission, cell: int) -> tuple[float, float, float]:
    """Local-NED position setpoint over ``cell``: x = n0 + north, y = e0 + east, z = -(alt + h)."""
    g, d = mission.grid, mission.deployment
    north, east = cell_centre_ne(cell, g.cols, g.cell_size_m)
    return (d.origin_ned_m[0] + north, d.origin_ned_m[1] + east,
            -(d.ruav_altitude_m + mission.radio.separation_m))


def nearest_cell(mission, x_m: float, y_m: float) -> int:
    """The grid cell whose centre is nearest to local-NED (x, y), clamped onto the grid."""
    g, d = mission.grid, mission.deployment
    r = int(np.clip(np.floor((x_m - d.origin_ned_m[0]) / g.cell_size_m), 0, g.rows - 1))
    c = int(np.clip(np.floor((y_m - d.origin_ned_m[1]) / g.cell_size_m), 0, g.cols - 1))
    return cell_index(r, c, g.cols)
