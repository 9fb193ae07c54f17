"""One episode from given initial conditions through the reference step (sim/model/reference.py).

``simulate_episode`` is what ``tuav simulate`` prints (``--json``) and what the end-to-end MAVLink
demo is compared with: the ground truth of one episode. Policies are resolved here once:
a policy file (greedy over available actions, docs/model.md's tie rule), a Q-table array, or one of
the named reference policies.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.core import grid
from companion.core.errors import UserError
from companion.core.policy_file import load_policy
from sim.model import reference as model

POLICY_NAMES = model.POLICY_NAMES

# (arrays, state, rng) -> action
ActionFn = Callable[[model.ModelArrays, model.EpisodeState, np.random.Generator], int]


@dataclass(frozen=True)
class ResolvedPolicy:
    name: str  # a named policy, or the policy file's path, or "q-table"
    choose: ActionFn
    fixed_start_cell: int | None  # static: always the centre cell
    charges: bool  # False for no-charge: the charger transmits nothing


def greedy_choice(q: np.ndarray) -> ActionFn:
    """Greedy over the available actions of the current cell (ties: hover, else lowest index)."""

    def choose(m: model.ModelArrays, s: model.EpisodeState, rng: np.random.Generator) -> int:
        return grid.greedy_action(q[model.observe(m, s)], model.available(m, s.cell))

    return choose


def random_choice(m: model.ModelArrays, s: model.EpisodeState, rng: np.random.Generator) -> int:
    """A uniformly random available action: one ``rng.integers`` draw per step."""
    avail = np.flatnonzero(model.available(m, s.cell))
    return int(avail[rng.integers(len(avail))])


def hover_choice(m: model.ModelArrays, s: model.EpisodeState, rng: np.random.Generator) -> int:
    return grid.HOVER


def oracle_choice(m: model.ModelArrays, s: model.EpisodeState, rng: np.random.Generator) -> int:
    return model.oracle_action(m, s)


def resolve_policy(mission, policy: str | Path | np.ndarray) -> ResolvedPolicy:
    """A named policy, a Q-table (array [states, 9]) or the path of a policy file (checked against the mission)."""
    m = model.model_arrays(mission)
    if isinstance(policy, np.ndarray):
        if policy.shape != (m.n_states, grid.N_ACTIONS):
            raise UserError(f"Q-table has shape {policy.shape}, mission {mission.source} needs ({m.n_states}, 9)")
        return ResolvedPolicy("q-table", greedy_choice(np.asarray(policy, dtype=np.float64)), None, True)
    name = str(policy)
    if name == "random":
        return ResolvedPolicy(name, random_choice, None, True)
    if name == "static":
        return ResolvedPolicy(name, hover_choice, m.centre_cell, True)
    if name == "oracle":
        return ResolvedPolicy(name, oracle_choice, None, True)
    if name == "no-charge":
        return ResolvedPolicy(name, hover_choice, None, False)
    if not Path(name).exists() and not name.endswith(".npz"):
        raise UserError(f"--policy: {name!r} is neither a policy file nor one of {', '.join(POLICY_NAMES)}")
    pol = load_policy(name, mission)
    return ResolvedPolicy(name, greedy_choice(pol.q), None, True)


def parse_start_cell(mission, start_cell) -> int:
    """(row, col) or a cell index -> cell index; UserError if off the grid."""
    g = mission.grid
    if isinstance(start_cell, (tuple, list)):
        if len(start_cell) != 2:
            raise UserError(f"start cell: expected (row, col), got {start_cell!r}")
        r, c = (int(x) for x in start_cell)
        if not (0 <= r < g.rows and 0 <= c < g.cols):
            raise UserError(f"start cell: ({r}, {c}) is outside the {g.rows} x {g.cols} grid of {mission.source}")
        return grid.cell_index(r, c, g.cols)
    k = int(start_cell)
    if not 0 <= k < g.n_cells:
        raise UserError(f"start cell: index {k} is outside 0..{g.n_cells - 1} ({mission.source})")
    return k


def check_batteries(mission, battery_wh) -> np.ndarray:
    """One initial battery per rUAV, each within [reserve, capacity]."""
    b = np.asarray(battery_wh, dtype=np.float64).ravel()
    bat = mission.battery
    if b.shape != (mission.n_ruavs,):
        raise UserError(f"batteries: expected {mission.n_ruavs} values (one per rUAV of {mission.source}), "
                        f"got {b.size}")
    for i, x in enumerate(b):
        if not (math.isfinite(x) and bat.reserve_wh <= x <= bat.capacity_wh):
            raise UserError(f"batteries: rUAV {i}: {x} Wh is outside [reserve {bat.reserve_wh}, "
                            f"capacity {bat.capacity_wh}] Wh")
    return b


def simulate_episode(mission, policy, battery_wh, start_cell, seed: int = 0) -> dict[str, Any]:
    """Run one episode; the dict ``tuav simulate --json`` prints.

    Each entry of ``steps`` is one decision at time ``t_s`` (the step's start): the ``action``
    taken there, the ``cell`` the charger holds for the step, each rUAV's ``battery_wh`` at the
    step's end, the energy each harvested during the step (``harvested_wh``, a list per rUAV),
    the rUAVs that ``left`` in it and the step's ``reward``. ``seed`` matters for ``random`` only.
    """
    pol = policy if isinstance(policy, ResolvedPolicy) else resolve_policy(mission, policy)
    m = model.model_arrays(mission)
    if not pol.charges:
        m = dataclasses.replace(m, harvest_w=np.zeros_like(m.harvest_w), step_power_w=None)
    b0 = check_batteries(mission, battery_wh)
    asked_cell = parse_start_cell(mission, start_cell)
    cell0 = asked_cell if pol.fixed_start_cell is None else pol.fixed_start_cell
    rng = np.random.default_rng(np.random.SeedSequence(int(seed)))
    s = model.initial_state(m, b0, cell0)
    steps: list[dict[str, Any]] = []
    for _ in range(m.max_steps()):
        if s.done:
            break
        t_s = s.t_s
        action = int(pol.choose(m, s, rng))
        r = model.step(m, s, action)
        steps.append({
            "t_s": t_s,
            "action": action,
            "cell": r.cell,
            "battery_wh": [float(x) for x in s.battery_wh],
            "harvested_wh": [float(x) for x in r.harvested_wh],
            "left": [int(i) for i in np.flatnonzero(r.left)],
            "reward": r.reward,
        })
    if not s.done:  # cannot happen for a validated mission (max Pr < Pc)
        raise RuntimeError("episode did not end within its step bound")
    ft_min = [float(x) / 60.0 for x in s.flying_time_s]
    g = mission.grid
    return {
        "mission": mission.name,
        "policy": pol.name,
        "seed": int(seed),
        "battery_wh": [float(x) for x in b0],
        "start_cell": list(grid.cell_rowcol(cell0, g.cols)),
        "start_cell_index": cell0,
        "start_cell_ignored": cell0 != asked_cell,
        "flying_time_min": ft_min,
        "mean_flying_time_min": float(np.mean(ft_min)),
        "harvested_wh_total": float(sum(sum(st["harvested_wh"]) for st in steps)),
        "return": float(sum(st["reward"] for st in steps)),
        "n_steps": len(steps),
        "steps": steps,
    }
