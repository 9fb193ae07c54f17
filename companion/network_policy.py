"""Network policies for fleets: the pickle-free ``.npz`` file, the observation and a numpy forward pass.

A network policy is a multilayer perceptron (ReLU hidden layers) from docs/model.md's fleet observation to
one head of 9 move values per charger. The joint move is chosen charger by charger in index order:
each takes its head's best move among those the joint-move rule leaves it (on the grid, not an
earlier charger's new cell, not a later charger's current cell, no swap with an earlier charger;
a charger that dropped out hovers); ties go to hover, then to the lowest action index. This module
needs numpy alone: the companion runs it, and the offline engine's compiled twin is tested against it.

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

from companion import grid
from companion.errors import UserError
from companion.policy_file import check_fingerprint, write_npz_atomically

FORMAT_NAME = "tuav-network-policy"
FORMAT_VERSION = 1
OBSERVATION = "fleet-v1"  # docs/model.md, "Fleets": per charger (row, col, live), per rUAV (battery, live, row, col)
ACTIVATION = "relu"


def observation_size(n_chargers: int, n_ruavs: int) -> int:
    return 3 * n_chargers + 4 * n_ruavs


def observation(rows: int, cols: int, capacity_wh: float, charger_cells, charger_live, ruav_cells, battery_wh,
                ruav_live) -> np.ndarray:
    """float64 [3K + 4n]: per charger its (row, col) scaled to [0, 1] and a live flag; per rUAV its battery
    fraction B / capacity (0 once gone), a live flag and its (row, col) scaled to [0, 1]."""
    rs, cs = max(1, rows - 1), max(1, cols - 1)
    k, n = len(charger_cells), len(ruav_cells)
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
    return out


@dataclass(frozen=True)
class NetworkPolicy:
    weights: tuple[np.ndarray, ...]  # w0 [in, h1], b0 [h1], w1 ..., last layer [h, 9K]
    n_chargers: int
    meta: dict[str, Any]
    path: str = "<memory>"

    @property
    def layer_sizes(self) -> list[int]:
        return [self.weights[0].shape[0]] + [w.shape[1] for w in self.weights[0::2]]

    def forward(self, obs: np.ndarray) -> np.ndarray:
        """[..., 9K] move values of each charger's head, for one observation or a batch."""
        h = np.asarray(obs, dtype=np.float64)
        n_layers = len(self.weights) // 2
        for li in range(n_layers):
            h = h @ self.weights[2 * li] + self.weights[2 * li + 1]
            if li < n_layers - 1:
                h = np.maximum(h, 0.0)
        return h

    def choose(self, obs: np.ndarray, charger_cells, dropped, next_cell: np.ndarray) -> list[int]:
        """The joint move (one action per charger) for one observation, by the joint-move rule."""
        return choose_joint(self.forward(obs).reshape(self.n_chargers, grid.N_ACTIONS), charger_cells, dropped,
                            next_cell)


def choose_joint(values: np.ndarray, charger_cells, dropped, next_cell: np.ndarray) -> list[int]:
    """Per charger in index order: the best allowed move of its head (ties: hover, then the lowest index)."""
    k = len(charger_cells)
    cur = [int(c) for c in charger_cells]
    new: list[int] = []
    acts: list[int] = []
    for j in range(k):
        if dropped[j]:
            acts.append(grid.HOVER)
            new.append(cur[j])
            continue
        allowed = np.zeros(grid.N_ACTIONS, dtype=bool)
        for a in range(grid.N_ACTIONS):
            nc = int(next_cell[cur[j], a])
            if nc < 0 or nc in new or any(nc == cur[o] for o in range(j + 1, k)):
                continue
            if any(nc == cur[o] and new[o] == cur[j] for o in range(j)):
                continue
            allowed[a] = True
        a = grid.greedy_action(values[j], allowed.astype(np.int8))
        acts.append(a)
        new.append(int(next_cell[cur[j], a]))
    return acts


def weights_sha256(weights) -> str:
    h = hashlib.sha256()
    for w in weights:
        h.update(np.ascontiguousarray(w, dtype=np.float64).tobytes())
    return h.hexdigest()


def architecture_of(weights, n_chargers: int) -> dict[str, Any]:
    sizes = [int(weights[0].shape[0])] + [int(w.shape[1]) for w in weights[0::2]]
    return {"kind": "mlp", "layers": sizes, "activation": ACTIVATION, "heads": n_chargers,
            "head_size": grid.N_ACTIONS, "observation": OBSERVATION}


def save_network_policy(path: str | Path, network: NetworkPolicy, mission, training: dict[str, Any]) -> Path:
    """Write atomically (temp file + rename)."""
    weights = [np.ascontiguousarray(w, dtype=np.float64) for w in network.weights]
    arch = architecture_of(weights, mission.n_chargers)
    if arch["layers"][0] != observation_size(mission.n_chargers, mission.n_ruavs) or \
            arch["layers"][-1] != grid.N_ACTIONS * mission.n_chargers:
        raise ValueError(f"network layers {arch['layers']} do not fit mission {mission.name}")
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
    if arch.get("activation") != ACTIVATION or arch.get("observation") != OBSERVATION or \
            arch.get("kind") != "mlp" or arch.get("head_size") != grid.N_ACTIONS:
        raise UserError(f"{p}: architecture {arch!r} is not one this companion runs (mlp, {ACTIVATION}, "
                        f"observation {OBSERVATION}, heads of {grid.N_ACTIONS})")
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
    size = observation_size(mission.n_chargers, mission.n_ruavs)
    if policy.layer_sizes[0] != size or policy.n_chargers != mission.n_chargers:
        raise UserError(f"{policy.path}: network takes {policy.layer_sizes[0]} inputs and {policy.n_chargers} heads, "
                        f"mission {mission.source} has {size} and {mission.n_chargers}")
