"""The fleet baselines' precomputed parts (docs/model.md, "Fleets"): best-static cells and the tours.

The per-step rules (random, lowest-/most-battery-first, tour) are in ``sim.engine.kernels.run_episode``.
"""

from __future__ import annotations

import functools
import itertools

import numpy as np

FLEET_POLICY_NAMES = ("random", "static", "best-static", "lowest-battery-first", "most-battery-first", "tour",
                      "no-charge")
BRUTE_FORCE_TOUR_MAX = 8  # a group up to this size gets its exact shortest tour; larger: nearest neighbour + 2-opt


def best_static_cells(pair_w: np.ndarray, ruav_cells: np.ndarray, k: int) -> np.ndarray:
    """The K distinct cells with the largest summed power to the rUAVs' start cells.

    Power adds over chargers, so these are the K cells of largest per-cell sum; ties go to the lower
    cell index (a stable sort).
    """
    summed = pair_w[:, ruav_cells].sum(axis=1)
    order = np.argsort(-summed, kind="stable")
    return np.ascontiguousarray(order[:k], dtype=np.int64)


def _rc(cells: np.ndarray, cols: int) -> np.ndarray:
    return np.stack([cells // cols, cells % cols], axis=1).astype(np.float64)


def kmeans_groups(ruav_cells: np.ndarray, cols: int, k: int, max_iter: int = 100) -> np.ndarray:
    """Group of each rUAV: k-means over their (row, col) cells (D: deterministic).

    Start: rUAV 0's cell, then repeatedly the rUAV farthest from the centres chosen so far (ties:
    lower index); then Lloyd's iterations (ties: the lower group) until nothing changes.
    """
    pts = _rc(ruav_cells, cols)
    n = len(pts)
    k_eff = min(k, n)
    centres = [pts[0]]
    while len(centres) < k_eff:
        d = np.min([((pts - c) ** 2).sum(axis=1) for c in centres], axis=0)
        centres.append(pts[int(np.argmax(d))])
    c = np.array(centres)
    group = np.full(n, -1)
    for _ in range(max_iter):
        d = ((pts[:, None, :] - c[None, :, :]) ** 2).sum(axis=2)
        new = np.argmin(d, axis=1)
        if np.array_equal(new, group):
            break
        group = new
        for j in range(k_eff):
            if (group == j).any():
                c[j] = pts[group == j].mean(axis=0)
    return group


def _steps(a: int, b: int, cols: int) -> int:
    """Moves between two cells: king moves, so the Chebyshev distance."""
    return max(abs(a // cols - b // cols), abs(a % cols - b % cols))


def _tour_length(order, cells, cols) -> int:
    return sum(_steps(cells[order[i]], cells[order[(i + 1) % len(order)]], cols) for i in range(len(order)))


def shortest_tour(members: list[int], ruav_cells: np.ndarray, cols: int) -> list[int]:
    """The group's shortest closed tour in moves (exact up to BRUTE_FORCE_TOUR_MAX members, starting with
    the lowest index; ties: the first permutation found), else nearest neighbour improved by 2-opt."""
    if len(members) <= 2:
        return list(members)
    if len(members) <= BRUTE_FORCE_TOUR_MAX:
        first, rest = members[0], members[1:]
        best, best_len = None, None
        for perm in itertools.permutations(rest):
            order = [first, *perm]
            length = _tour_length(order, ruav_cells, cols)
            if best_len is None or length < best_len:
                best, best_len = order, length
        return best
    order = [members[0]]
    left = list(members[1:])
    while left:
        nxt = min(left, key=lambda m: (_steps(ruav_cells[order[-1]], ruav_cells[m], cols), m))
        order.append(nxt)
        left.remove(nxt)
    improved = True
    while improved:
        improved = False
        for i in range(1, len(order) - 1):
            for j in range(i + 1, len(order)):
                cand = order[:i] + order[i:j + 1][::-1] + order[j + 1:]
                if _tour_length(cand, ruav_cells, cols) < _tour_length(order, ruav_cells, cols):
                    order, improved = cand, True
    return order


def tours(ruav_cells: np.ndarray, cols: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """int64 [K, n] rUAV indices of each charger's tour (-1 padded) and int64 [K] tour lengths."""
    tour, length = _tours(tuple(int(c) for c in ruav_cells), int(cols), int(k))
    return tour.copy(), length.copy()  # copies: the cached arrays stay as computed


@functools.lru_cache(maxsize=64)
def _tours(ruav_cells: tuple[int, ...], cols: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """``tours``, once per rUAV layout: every evaluation builds the mission's arrays (model_arrays), and the
    exact tours of city-10x10's groups took 8 ms of its ~250 ms random-policy evaluation (measured)."""
    ruav_cells = np.array(ruav_cells, dtype=np.int64)
    n = len(ruav_cells)
    group = kmeans_groups(ruav_cells, cols, k)
    tour = np.full((k, n), -1, dtype=np.int64)
    length = np.zeros(k, dtype=np.int64)
    for j in range(k):
        members = [i for i in range(n) if group[i] == j]
        order = shortest_tour(members, ruav_cells, cols)
        tour[j, : len(order)] = order
        length[j] = len(order)
    return tour, length
