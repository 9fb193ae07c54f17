"""The decision: state from the rUAV levels, greedy action, target cell, setpoint — all precomputed.

At load time the greedy action of every state (``grid.greedy_action`` over the available
actions, hover on ties), the next cell (``grid.transition_table``) and every cell's setpoint
(``grid.cell_setpoint_ned``, clamped by the geofence) are tabulated, so a decision in flight is a
few integer operations and two table look-ups; nothing is loaded or allocated per decision.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.core import grid
from companion.geofence import Geofence


@dataclass(frozen=True)
class Decision:
    state: int
    levels: tuple[int, ...]
    action: int
    cell: int  # the cell the charger is at when deciding
    target_cell: int
    setpoint_ned: tuple[float, float, float]


class DecisionTable:
    def __init__(self, mission, q: np.ndarray, fence: Geofence | None = None):
        g = mission.grid
        self.mission = mission
        self.levels_n = mission.battery.levels
        self.n_ruavs = mission.n_ruavs
        self.capacity_wh = mission.battery.capacity_wh
        self.next_cell = grid.transition_table(g.rows, g.cols)
        n_states = grid.n_states(g.n_cells, self.n_ruavs, self.levels_n)
        if q.shape != (n_states, grid.N_ACTIONS):
            raise ValueError(f"Q-table shape {q.shape} != ({n_states}, {grid.N_ACTIONS})")
        per_cell = self.levels_n ** self.n_ruavs
        greedy = np.empty(n_states, dtype=np.int64)
        for s in range(n_states):
            cell = s // per_cell
            greedy[s] = grid.greedy_action(q[s], self.next_cell[cell] >= 0)
        self.greedy = greedy.tolist()  # plain lists: the fastest look-up from Python
        self.next_cell_list = self.next_cell.tolist()
        self.fence = fence or Geofence.for_mission(mission)
        self.setpoints: list[tuple[float, float, float]] = []
        self.clamped_cells: list[int] = []
        for cell in range(g.n_cells):
            sp, moved = self.fence.clamp(*grid.cell_setpoint_ned(mission, cell))
            self.setpoints.append(sp)
            if moved:
                self.clamped_cells.append(cell)

    def level(self, battery_wh: float | None, live: bool) -> int:
        if battery_wh is None:
            return 0
        return grid.battery_level(battery_wh, self.capacity_wh, self.levels_n, live)

    def decide(self, cell: int, levels) -> Decision:
        s = grid.state_index(cell, levels, self.levels_n)
        a = self.greedy[s]
        nxt = self.next_cell_list[cell][a]
        return Decision(s, tuple(levels), a, cell, nxt, self.setpoints[nxt])
