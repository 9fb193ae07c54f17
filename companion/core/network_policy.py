"""Network policies for fleets: the pickle-free ``.npz`` file, the observation and a numpy forward pass.

A network policy is a multilayer perceptron (ReLU hidden layers) from docs/model.md's fleet observation to
one head of 9 move values per charger, optionally on top of a prior: the network then also takes
most-battery-first's move of each charger (one-hot, 9 per charger, after the observation), and that
move gets ``bonus`` added to its value (a residual policy: with a zero last layer it is
most-battery-first exactly). The joint move is chosen charger by charger in index order:
each takes its head's best move among those the joint-move rule leaves it (on the grid, not an
earlier charger's new cell, not a later charger's current cell, no swap with an earlier charger;
a charger that dropped out hovers: ``move_left``); ties go to hover, then to the lowest action index
(``greedy_in_row``). This module needs numpy alone. It is also the one home of the fleet's rules (the
joint-move rule and the greedy choice, at the end): the offline engine compiles those functions as
they are, and its network pass is tested against this one.

File: arrays ``w0, b0, w1, b1, ...`` (float64) and ``meta`` (a JSON string: format, version, mission
fingerprint, architecture, sha256 of the weights, training). Loaded with ``allow_pickle=False`` and
refused when corrupt, truncated, pickled, non-finite, misshapen, altered, of another architecture
or trained for another mission.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.core import grid
from companion.core.errors import UserError
from companion.core.policy_file import check_fingerprint, write_npz_atomically

FORMAT_NAME = "tuav-network-policy"
FORMAT_VERSION = 1
# The observations a network may take; each is a prefix of the next, so one array serves them all.
# fleet-v1: docs/model.md, "Fleets": per charger (row, col, live), per rUAV (battery, live, row, col).
# fleet-v2 (D): fleet-v1, then per rUAV the (row, col) it will be on during the coming step: a path
# rUAV's next path cell (the mission and the step count give it), every other rUAV's current cell.
# MODEL.md's observation shows where moving rUAVs are, not where they will be; a learner that sees
# where they go can meet them there.
OBSERVATIONS = ("fleet-v1", "fleet-v2")
OBSERVATION = "fleet-v2"  # what ``observation()`` builds (fleet-v1 is its prefix)
ACTIVATION = "relu"
PRIORS = ("most-battery-first",)


def observation_size(n_chargers: int, n_ruavs: int, version: str = OBSERVATION) -> int:
    return 3 * n_chargers + (4 if version == "fleet-v1" else 6) * n_ruavs


def input_size(n_chargers: int, n_ruavs: int, version: str, prior: bool) -> int:
    """A network's input: the observation, then with a prior its moves one-hot (9 per charger)."""
    return observation_size(n_chargers, n_ruavs, version) + (grid.N_ACTIONS * n_chargers if prior else 0)


def moves_onehot(moves: np.ndarray) -> np.ndarray:
    """float [m, K, 9]: 1 at each charger's move."""
    out = np.zeros((*moves.shape, grid.N_ACTIONS))
    np.put_along_axis(out, moves[..., None], 1.0, axis=-1)
    return out


def with_prior_moves(obs: np.ndarray, n_obs: int, moves: np.ndarray) -> np.ndarray:
    """[m, n_obs + 9K]: the observations' first ``n_obs`` entries, then each charger's prior move one-hot."""
    m, k = moves.shape
    return np.concatenate([obs[:, :n_obs], moves_onehot(moves).reshape(m, k * grid.N_ACTIONS)], axis=1)


def observation(rows: int, cols: int, capacity_wh: float, charger_cells, charger_live, ruav_cells, battery_wh,
                ruav_live, ruav_next_cells=None) -> np.ndarray:
    """float64 [3K + 6n] (fleet-v2; its first 3K + 4n entries are fleet-v1): per charger its (row, col)
    scaled to [0, 1] and a live flag; per rUAV its battery fraction B / capacity (0 once gone), a live
    flag and its (row, col) scaled to [0, 1]; then per rUAV the scaled (row, col) of
    ``ruav_next_cells`` (default: the current cells)."""
    rs, cs = max(1, rows - 1), max(1, cols - 1)
    k, n = len(charger_cells), len(ruav_cells)
    nxt = ruav_cells if ruav_next_cells is None else ruav_next_cells
    out = np.empty(observation_size(k, n))
    for j in range(k):
        out[3 * j] = (charger_cells[j] // cols) / rs
        out[3 * j + 1] = (charger_cells[j] % cols) / cs
        out[3 * j + 2] = 1.0 if charger_live[j] else 0.0
    o = 3 * k
    for i in range(n):
        out[o + 4 * i] = battery_wh[i] / capacity_wh if ruav_live[i] else 0.0
        out[o + 4 * i + 1] = 1.0 if ruav_live[i] else 0.0
        out[o + 4 * i + 2] = (ruav_cells[i] // cols) / rs
        out[o + 4 * i + 3] = (ruav_cells[i] % cols) / cs
    o += 4 * n
    for i in range(n):
        out[o + 2 * i] = (nxt[i] // cols) / rs
        out[o + 2 * i + 1] = (nxt[i] % cols) / cs
    return out


def _obs_cells(rows: int, cols: int, obs: np.ndarray, first: int, count: int, stride: int) -> np.ndarray:
    """Cells read back from the scaled (row, col) pairs at ``first + stride * i`` of observations [m, ...]."""
    r = np.rint(obs[:, first:first + stride * count:stride] * max(1, rows - 1)).astype(np.int64)
    c = np.rint(obs[:, first + 1:first + 1 + stride * count:stride] * max(1, cols - 1)).astype(np.int64)
    return r * cols + c


def most_battery_first_moves(rows: int, cols: int, next_cell: np.ndarray, n_chargers: int, n_ruavs: int,
                             obs: np.ndarray) -> np.ndarray:
    """int [m, K]: the move most-battery-first takes from each observation [m, >= 3K + 4n] (the engine's
    rule, on a batch: each live charger in index order claims the live unclaimed rUAV of most battery
    and takes the move closest to its cell, Chebyshev then Euclidean, ties the lower action, among the
    moves the joint-move rule leaves it; hover when nothing is better). A network's prior, and the
    DQfD learner's labels (tests check it against the engine's own moves)."""
    m = obs.shape[0]
    k, n = n_chargers, n_ruavs
    cur = _obs_cells(rows, cols, obs, 0, k, 3)
    dropped = obs[:, 2:3 * k:3] < 0.5
    rcell = _obs_cells(rows, cols, obs, 3 * k + 2, n, 4)
    battery = obs[:, 3 * k:3 * k + 4 * n:4]
    live = obs[:, 3 * k + 1:3 * k + 4 * n:4] > 0.5
    free = live.copy()
    rows_idx = np.arange(m)
    new = cur.copy()
    acts = np.full((m, k), grid.HOVER, dtype=np.int64)

    def dist_key(cell, tgt):
        dr = np.abs(cell // cols - tgt // cols)
        dc = np.abs(cell % cols - tgt % cols)
        return np.maximum(dr, dc) * 1_000_000 + dr * dr + dc * dc

    for j in range(k):
        active = ~dropped[:, j] & free.any(axis=1)
        ti = np.where(free, battery, -np.inf).argmax(axis=1)  # the first of the largest
        free[rows_idx[active], ti[active]] = False
        tgt = rcell[rows_idx, ti]
        best_d = dist_key(cur[:, j], tgt)
        best_a = np.full(m, grid.HOVER, dtype=np.int64)
        for a in range(grid.N_ACTIONS):
            nc = next_cell[cur[:, j], a]
            ok = nc >= 0
            for o in range(k):  # move_left's rule, on the batch
                if o < j:
                    ok &= ~moves_clash(cur[:, o], new[:, o], cur[:, j], nc)
                if o > j:
                    ok &= ~moves_clash(cur[:, o], cur[:, o], cur[:, j], nc)
            d = dist_key(np.where(ok, nc, 0), tgt)
            better = ok & active & (d < best_d)
            best_d = np.where(better, d, best_d)
            best_a = np.where(better, a, best_a)
        acts[:, j] = best_a
        new[:, j] = next_cell[cur[:, j], best_a]
    return acts


@dataclass(frozen=True)
class NetworkPolicy:
    weights: tuple[np.ndarray, ...]  # w0 [in, h1], b0 [h1], w1 ..., last layer [h, 9K]
    n_chargers: int
    meta: dict[str, Any]
    path: str = "<memory>"

    @property
    def layer_sizes(self) -> list[int]:
        return [self.weights[0].shape[0]] + [w.shape[1] for w in self.weights[0::2]]

    @property
    def prior_bonus(self) -> float:
        """The value added to most-battery-first's move of each charger (0: no prior)."""
        prior = self.meta.get("architecture", {}).get("prior")
        return float(prior["bonus"]) if prior else 0.0

    def forward(self, obs: np.ndarray) -> np.ndarray:
        """[..., 9K] the network's outputs for one input or a batch (with a prior: the observation and the
        prior's moves, ``with_prior_moves``; its bonus not included); an input longer than the network's
        (fleet-v2 for a fleet-v1 network) is cut."""
        h = np.asarray(obs, dtype=np.float64)[..., :self.layer_sizes[0]]
        n_layers = len(self.weights) // 2
        for li in range(n_layers):
            h = h @ self.weights[2 * li] + self.weights[2 * li + 1]
            if li < n_layers - 1:
                h = np.maximum(h, 0.0)
        return h

    def values(self, obs: np.ndarray, rows: int, cols: int, next_cell: np.ndarray, n_ruavs: int) -> np.ndarray:
        """[K, 9] move values for one observation, the prior's bonus included."""
        if self.prior_bonus <= 0.0:
            return self.forward(obs).reshape(self.n_chargers, grid.N_ACTIONS)
        if rows < 1 or cols < 1 or n_ruavs < 1:
            raise ValueError(f"{self.path}: a network with a prior needs the grid's rows and cols and the number of "
                             f"rUAVs (got {rows}, {cols}, {n_ruavs})")
        o = np.asarray(obs, dtype=np.float64)[None, :]
        prior = most_battery_first_moves(rows, cols, next_cell, self.n_chargers, n_ruavs, o)
        n_obs = self.layer_sizes[0] - grid.N_ACTIONS * self.n_chargers
        v = self.forward(with_prior_moves(o, n_obs, prior)[0]).reshape(self.n_chargers, grid.N_ACTIONS)
        v[np.arange(self.n_chargers), prior[0]] += self.prior_bonus
        return v

    def choose(self, obs: np.ndarray, charger_cells, dropped, next_cell: np.ndarray, rows: int = 0, cols: int = 0,
               n_ruavs: int = 0) -> list[int]:
        """The joint move (one action per charger) for one observation, by the joint-move rule (a network
        with a prior needs the grid's ``rows``, ``cols`` and the mission's ``n_ruavs``)."""
        return choose_joint(self.values(obs, rows, cols, next_cell, n_ruavs), charger_cells, dropped, next_cell)


def choose_joint(values: np.ndarray, charger_cells, dropped, next_cell: np.ndarray) -> list[int]:
    """Per charger in index order: the best move of its head that ``move_left`` allows it (ties: hover, then
    the lowest index); a charger that dropped out hovers."""
    k = len(charger_cells)
    cur = [int(c) for c in charger_cells]
    new = list(cur)
    acts: list[int] = []
    masked = np.empty((1, grid.N_ACTIONS))
    for j in range(k):
        a = grid.HOVER
        if not dropped[j]:
            for b in range(grid.N_ACTIONS):
                masked[0, b] = values[j][b] if move_left(cur, new, j, int(next_cell[cur[j], b])) else -np.inf
            a = greedy_in_row(masked, 0, grid.N_ACTIONS, grid.HOVER)
        acts.append(a)
        new[j] = int(next_cell[cur[j], a])
    return acts


# ---------------------------------------------------------------- the rules, written once
#
# docs/model.md, "Fleets": the joint-move rule and the greedy choice. Plain loops, comparisons and
# indexing only, so that the offline engine compiles these very functions with numba
# (sim/engine/kernels.py) while the companion runs them as they are; ``moves_clash`` also works
# elementwise on arrays (``most_battery_first_moves``).


def moves_clash(cur_a, new_a, cur_b, new_b):
    """Two chargers' moves ``cur_a -> new_a`` and ``cur_b -> new_b`` clash: the same new cell, or a swap."""
    return (new_a == new_b) | ((new_a == cur_b) & (new_b == cur_a))


def joint_move_ok(cur, new):
    """The joint-move rule: every charger's new cell on the grid (-1: off it) and no two moves clashing."""
    k = len(cur)
    for i in range(k):
        if new[i] < 0:
            return False
        for j in range(i + 1, k):
            if moves_clash(cur[i], new[i], cur[j], new[j]):
                return False
    return True


def move_left(cur, new, j, nc):
    """The stricter rule of chargers that choose one by one in index order: may charger ``j`` move to cell
    ``nc`` when chargers ``0..j-1`` have chosen ``new[:j]`` and the later ones still stand on ``cur``? The
    later ones are taken to hover, so whatever they then choose by this rule, the joint move is
    available (``joint_move_ok``)."""
    if nc < 0:
        return False
    for o in range(len(cur)):
        if o < j and moves_clash(cur[o], new[o], cur[j], nc):
            return False
        if o > j and moves_clash(cur[o], cur[o], cur[j], nc):
            return False
    return True


def max_in_row(values, r, n):
    """The largest of ``values[r, :n]``."""
    best = values[r, 0]
    for a in range(1, n):
        best = max(best, values[r, a])
    return best


def greedy_in_row(values, r, n, hover):
    """The greedy choice: the argmax of ``values[r, :n]``, where -inf marks what is unavailable; ties go to
    ``hover`` when it is among the best, else to the lowest index (``hover`` for an all -inf row)."""
    best = max_in_row(values, r, n)
    if values[r, hover] == best:  # hover is -inf (never best) where it is unavailable
        return hover
    for a in range(n):
        if values[r, a] == best:
            return a
    return hover


def weights_sha256(weights) -> str:
    h = hashlib.sha256()
    for w in weights:
        h.update(np.ascontiguousarray(w, dtype=np.float64).tobytes())
    return h.hexdigest()


def architecture_of(weights, n_chargers: int, observation_name: str = "fleet-v1",
                    prior_bonus: float = 0.0) -> dict[str, Any]:
    sizes = [int(weights[0].shape[0])] + [int(w.shape[1]) for w in weights[0::2]]
    arch = {"kind": "mlp", "layers": sizes, "activation": ACTIVATION, "heads": n_chargers,
            "head_size": grid.N_ACTIONS, "observation": observation_name}
    if prior_bonus > 0.0:
        arch["prior"] = {"policy": "most-battery-first", "bonus": float(prior_bonus)}
    return arch


def save_network_policy(path: str | Path, network: NetworkPolicy, mission, training: dict[str, Any]) -> Path:
    """Write atomically (temp file + rename)."""
    weights = [np.ascontiguousarray(w, dtype=np.float64) for w in network.weights]
    prior = network.prior_bonus > 0.0
    sizes = {input_size(mission.n_chargers, mission.n_ruavs, v, prior): v for v in OBSERVATIONS}
    n_in = int(weights[0].shape[0])
    if n_in not in sizes or int(weights[-1].shape[0]) != grid.N_ACTIONS * mission.n_chargers:
        raise ValueError(f"network of {n_in} inputs and {weights[-1].shape[0]} outputs does not fit mission "
                         f"{mission.name}")
    arch = architecture_of(weights, mission.n_chargers, sizes[n_in], network.prior_bonus)
    meta = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "mission": mission.name,
            "fingerprint": mission.fingerprint(), "architecture": arch, "weights_sha256": weights_sha256(weights),
            "training": training}
    arrays = {}
    for li in range(len(weights) // 2):
        arrays[f"w{li}"] = weights[2 * li]
        arrays[f"b{li}"] = weights[2 * li + 1]
    return write_npz_atomically(path, meta, **arrays)


def load_network_policy(path: str | Path, mission=None) -> NetworkPolicy:
    """Load and verify a network policy; with ``mission``, refuse one trained for another mission."""
    p = str(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            names = set(z.files)
            if "meta" not in names:
                raise UserError(f"{p}: not a tuav network policy: no 'meta' array (found {sorted(names)})")
            meta_arr = z["meta"]
            arrays = {name: z[name] for name in names if name != "meta"}
    except UserError:
        raise
    except FileNotFoundError:
        raise UserError(f"{p}: policy file not found") from None
    except ValueError as e:
        raise UserError(f"{p}: refused: the file holds a pickled object or is not a valid .npz ({e})") from None
    except (OSError, EOFError, zipfile.BadZipFile, KeyError) as e:
        raise UserError(f"{p}: corrupt or truncated policy file ({type(e).__name__}: {e})") from None
    if meta_arr.dtype.kind != "U" or meta_arr.shape != ():
        raise UserError(f"{p}: 'meta' must be a JSON string, got dtype {meta_arr.dtype} shape {meta_arr.shape}")
    try:
        meta = json.loads(str(meta_arr))
    except json.JSONDecodeError as e:
        raise UserError(f"{p}: 'meta' is not valid JSON ({e})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_NAME:
        got = meta.get("format") if isinstance(meta, dict) else None
        raise UserError(f"{p}: format is {got!r}, expected {FORMAT_NAME!r}")
    if meta.get("version") != FORMAT_VERSION:
        raise UserError(f"{p}: format version {meta.get('version')!r} is not supported (expected {FORMAT_VERSION})")
    for key in ("fingerprint", "architecture", "weights_sha256", "training"):
        if key not in meta:
            raise UserError(f"{p}: metadata lacks '{key}'")
    arch = meta["architecture"]
    layers = arch.get("layers") if isinstance(arch, dict) else None
    if not (isinstance(layers, list) and len(layers) >= 2 and all(isinstance(x, int) and x > 0 for x in layers)):
        raise UserError(f"{p}: architecture.layers must be a list of positive sizes, got {layers!r}")
    if arch.get("activation") != ACTIVATION or arch.get("observation") not in OBSERVATIONS or \
            arch.get("kind") != "mlp" or arch.get("head_size") != grid.N_ACTIONS:
        raise UserError(f"{p}: architecture {arch!r} is not one this companion runs (mlp, {ACTIVATION}, "
                        f"observation one of {', '.join(OBSERVATIONS)}, heads of {grid.N_ACTIONS})")
    prior = arch.get("prior")
    if prior is not None:
        bonus = prior.get("bonus") if isinstance(prior, dict) else None
        if not (isinstance(prior, dict) and prior.get("policy") in PRIORS and set(prior) == {"policy", "bonus"}
                and isinstance(bonus, float) and np.isfinite(bonus) and bonus > 0.0):
            raise UserError(f"{p}: architecture.prior {prior!r} is not one this companion runs (expected "
                            f"{{'policy': one of {', '.join(PRIORS)}, 'bonus': a positive number}})")
    weights = []
    for li in range(len(layers) - 1):
        for name, shape in ((f"w{li}", (layers[li], layers[li + 1])), (f"b{li}", (layers[li + 1],))):
            a = arrays.get(name)
            if a is None:
                raise UserError(f"{p}: array '{name}' is missing (architecture {layers})")
            if a.dtype != np.float64 or a.shape != shape:
                raise UserError(f"{p}: '{name}' must be float64 of shape {shape}, got {a.dtype} {a.shape}")
            if not np.all(np.isfinite(a)):
                raise UserError(f"{p}: '{name}' holds NaN or inf values")
            weights.append(a)
    extra = sorted(set(arrays) - {f"{c}{li}" for li in range(len(layers) - 1) for c in "wb"})
    if extra:
        raise UserError(f"{p}: unexpected arrays {extra} for architecture {layers}")
    if weights_sha256(weights) != meta["weights_sha256"]:
        raise UserError(f"{p}: checksum mismatch: the weights do not match their recorded sha256 (file altered or "
                        "damaged)")
    heads = arch.get("heads")
    if not isinstance(heads, int) or heads < 1 or layers[-1] != heads * grid.N_ACTIONS:
        raise UserError(f"{p}: architecture heads {heads!r} do not match the output size {layers[-1]}")
    pol = NetworkPolicy(tuple(weights), heads, meta, p)
    if mission is not None:
        check_network_matches(pol, mission)
    return pol


def check_network_matches(policy: NetworkPolicy, mission) -> None:
    check_fingerprint(policy.path, policy.meta, mission)
    size = input_size(mission.n_chargers, mission.n_ruavs, policy.meta["architecture"]["observation"],
                      policy.prior_bonus > 0.0)
    if policy.layer_sizes[0] != size or policy.n_chargers != mission.n_chargers:
        raise UserError(f"{policy.path}: network takes {policy.layer_sizes[0]} inputs and {policy.n_chargers} heads, "
                        f"mission {mission.source} has {size} and {mission.n_chargers}")
