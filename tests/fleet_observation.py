"""Reading a fleet observation back in tests, from its documented layout (docs/model.md), not from
the product's own decoder: cells are (row, col) pairs scaled to [0, 1]."""

from __future__ import annotations

import numpy as np


def observed_cells(rows: int, cols: int, obs: np.ndarray, first: int, count: int, stride: int) -> np.ndarray:
    """int [m, count]: the cells whose scaled (row, col) pairs are at ``first + stride * i`` of each
    observation row of ``obs`` [m, ...]."""
    r = np.rint(obs[:, first:first + stride * count:stride] * max(1, rows - 1)).astype(np.int64)
    c = np.rint(obs[:, first + 1:first + 1 + stride * count:stride] * max(1, cols - 1)).astype(np.int64)
    return r * cols + c
