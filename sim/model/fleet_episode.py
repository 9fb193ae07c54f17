"""One fleet episode, recorded step by step: what ``tuav simulate`` prints for a fleet mission.

A one-charger static mission keeps ``sim.model.episode`` (the reference step, today's output); every
other mission runs here, through the compiled fleet engine with recording on.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from companion.core import grid
from companion.core.errors import UserError
from sim.engine import kernels as engine
from sim.evaluate.baselines import FLEET_POLICY_NAMES
from sim.evaluate.fleet import POLICY_KINDS, mask_table
from sim.learn.qlearning import STREAM_RANDOM_POLICY, stream
from sim.model.episode import check_batteries
from sim.model.reference import ModelArrays, model_arrays


def record_episode(fa: ModelArrays, kind: int, q: np.ndarray, battery_wh, charger_cells, key: int,
                   rng: np.random.Generator, actions=None, net=None) -> dict[str, np.ndarray]:
    """Run one episode with recording; per step: charger cells, rUAV cells, batteries, harvest, reward,
    joint action; ``flying_time_min`` [n] and ``steps``. KIND_ACTIONS replays ``actions`` (joint)."""
    t_max = fa.max_steps() if actions is None else len(actions)
    rec = engine.recording(t_max, fa.n_chargers, fa.n_ruavs)
    ft = np.empty(fa.n_ruavs)
    steps, total = engine.run_episode(engine.policy_args(kind, q, actions, net),
                                      np.ascontiguousarray(battery_wh, dtype=np.float64),
                                      np.ascontiguousarray(charger_cells, dtype=np.int64), np.uint64(key), rng,
                                      engine.kernel_args(fa), engine.no_learning(), rec, ft)
    if steps < 0:
        k = -steps - 1
        raise ValueError(f"joint action {actions[k]} at step {k} is unavailable")
    return {"charger_cells": rec.ccell[:steps], "ruav_cells": rec.rcell[:steps], "battery_wh": rec.battery[:steps],
            "harvested_wh": rec.harvest[:steps], "reward": rec.reward[:steps], "joint_action": rec.action[:steps],
            "flying_time_min": ft / 60.0, "steps": steps, "harvested_wh_total": total}


def run_actions(fa: ModelArrays, battery_wh, charger_cells, joint_actions, key: int = 0) -> dict[str, np.ndarray]:
    """The engine's dynamics under a given joint-action sequence (for tests and step-by-step tools)."""
    return record_episode(fa, engine.KIND_ACTIONS, np.zeros((1, 1)), battery_wh, charger_cells, key,
                          np.random.default_rng(0), actions=joint_actions)


def parse_start_cells(mission, cells) -> np.ndarray:
    """One (row, col) per charger, on the grid and distinct; UserError otherwise."""
    g, k = mission.grid, mission.n_chargers
    if len(cells) != k:
        raise UserError(f"--start-cell: mission {mission.source} has {k} chargers: give --start-cell R,C {k} times "
                        f"(got {len(cells)})")
    out = []
    for j, (r, c) in enumerate(cells):
        if not (0 <= r < g.rows and 0 <= c < g.cols):
            raise UserError(f"--start-cell: charger {j}: ({r}, {c}) is outside the {g.rows} x {g.cols} grid")
        out.append(r * g.cols + c)
    if len(set(out)) != k:
        raise UserError(f"--start-cell: chargers must start in distinct cells, got {[list(c) for c in cells]}")
    return np.array(out, dtype=np.int64)


def resolve_fleet_policy(mission, fa: ModelArrays, policy):
    """(label, kind, masked table or network policy): a named baseline, a policy file for this mission, a
    joint Q-table array or a network policy object."""
    if isinstance(policy, np.ndarray):
        return "q-table", engine.KIND_TABLE, mask_table(fa, policy)
    if hasattr(policy, "weights"):
        return "network", -1, policy
    name = str(policy)
    if name in POLICY_KINDS:
        return name, POLICY_KINDS[name], None
    if name == "no-charge":
        return name, engine.KIND_STATIC, None
    if not name.endswith(".npz"):
        raise UserError(f"--policy: {name!r} is neither a policy file nor one of {', '.join(FLEET_POLICY_NAMES)}")
    from sim.evaluate.policies import load_fleet_policy

    pol = load_fleet_policy(name, mission)
    if hasattr(pol, "weights"):
        return name, -1, pol
    return name, engine.KIND_TABLE, mask_table(fa, pol.q)


def simulate_fleet_episode(mission, policy, battery_wh, start_cells, seed: int = 0, key: int = 0) -> dict[str, Any]:
    """One fleet episode; the dict ``tuav simulate --json`` prints (every charger's path per step)."""
    fa = model_arrays(mission)
    b0 = check_batteries(mission, battery_wh)
    asked = parse_start_cells(mission, start_cells)
    label, kind, extra = resolve_fleet_policy(mission, fa, policy)
    cells0 = asked
    if label in ("static", "best-static"):
        cells0 = (fa.static_cells if label == "static" else fa.best_static_cells).copy()
    if label == "no-charge":
        import dataclasses

        fa = dataclasses.replace(fa, pair_w=np.zeros_like(fa.pair_w), harvest_w=np.zeros_like(fa.harvest_w))
    rng = stream(seed, STREAM_RANDOM_POLICY)
    if kind == -1:
        rec = record_episode(fa, engine.KIND_NETWORK, np.zeros((1, 1)), b0, cells0, key, rng,
                             net=engine.net_flat(extra.weights, extra.prior_bonus))
    else:
        q = extra if extra is not None else np.zeros((1, 1))
        rec = record_episode(fa, kind, q, b0, cells0, key, rng)
    cols = mission.grid.cols
    steps = []
    for t in range(rec["steps"]):
        steps.append({
            "t_s": t * fa.step_s,
            "actions": fe_split(int(rec["joint_action"][t]), fa.n_chargers),
            "charger_cells": [list(grid.cell_rowcol(c, cols)) for c in rec["charger_cells"][t]],
            "ruav_cells": [list(grid.cell_rowcol(c, cols)) for c in rec["ruav_cells"][t]],
            "battery_wh": [float(x) for x in rec["battery_wh"][t]],
            "harvested_wh": float(rec["harvested_wh"][t]),
            "reward": float(rec["reward"][t]),
        })
    ft = [float(x) for x in rec["flying_time_min"]]
    return {
        "mission": mission.name, "policy": label, "seed": int(seed), "key": int(key),
        "n_chargers": fa.n_chargers,
        "battery_wh": [float(x) for x in b0],
        "start_cells": [list(grid.cell_rowcol(c, cols)) for c in cells0],
        "start_cells_ignored": bool((cells0 != asked).any()),
        "flying_time_min": ft, "mean_flying_time_min": float(np.mean(ft)), "min_flying_time_min": float(min(ft)),
        "harvested_wh_total": float(rec["harvested_wh_total"]), "return": float(rec["reward"].sum()),
        "n_steps": int(rec["steps"]),
        "charger_paths": [[list(grid.cell_rowcol(c, cols)) for c in rec["charger_cells"][:, j]]
                          for j in range(fa.n_chargers)],
        "steps": steps,
    }


def fe_split(ja: int, k: int) -> list[int]:
    out = []
    for _ in range(k):
        ja, a = divmod(ja, grid.N_ACTIONS)
        out.append(a)
    return out[::-1]


def format_fleet_table(result: dict) -> str:
    k = result["n_chargers"]
    n = len(result["battery_wh"])
    lines = [f"mission {result['mission']}, policy {result['policy']}, seed {result['seed']}, {k} chargers",
             "start cells " + " ".join(f"({r},{c})" for r, c in result["start_cells"])
             + ("  (--start-cell ignored: this policy has fixed cells)" if result["start_cells_ignored"] else ""),
             f"initial batteries (Wh): {', '.join(f'{b:.2f}' for b in result['battery_wh'])}", ""]
    head = f"{'t_s':>7} " + " ".join(f"{'tUAV' + str(j):>7}" for j in range(k)) + " " \
        + " ".join(f"{'B' + str(i):>7}" for i in range(n)) + f" {'harv_wh':>9} {'reward':>9}"
    lines.append(head)
    for st in result["steps"]:
        lines.append(f"{st['t_s']:7.0f} " + " ".join(f"{f'({r},{c})':>7}" for r, c in st["charger_cells"]) + " "
                     + " ".join(f"{b:7.2f}" for b in st["battery_wh"])
                     + f" {st['harvested_wh']:9.5f} {st['reward']:9.3f}")
    lines += ["", (f"steps: {result['n_steps']}, harvested {result['harvested_wh_total']:.4f} Wh, "
                  f"return {result['return']:.3f}"),
              "flying time (min): " + ", ".join(f"rUAV {i} {t:.3f}" for i, t in enumerate(result["flying_time_min"]))
              + f"; mean {result['mean_flying_time_min']:.3f}, min {result['min_flying_time_min']:.3f}"]
    for j, path in enumerate(result["charger_paths"]):
        lines.append(f"charger {j} path: " + _runs(path))
    return "\n".join(lines)


def _runs(path) -> str:
    """A path as cells with repeat counts: (1,1) (1,2) (3,3)x301."""
    out = []
    for cell in path:
        if out and out[-1][0] == cell:
            out[-1][1] += 1
        else:
            out.append([cell, 1])
    return " ".join(f"({r},{c})" + (f"x{k}" if k > 1 else "") for (r, c), k in out)
