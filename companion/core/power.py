"""Friis free-space received power (docs/model.md, "World"): the one power model.

Used by the mission loader (to refuse a mission that never ends), the simulator's power table and
the rUAV emulator, which applies it to the charger's actual position.
"""

from __future__ import annotations

import math

import numpy as np

SPEED_OF_LIGHT_M_S = 299_792_458.0


def dbi_to_linear(dbi: float) -> float:
    return 10.0 ** (dbi / 10.0)


def friis_received_power_w(distance_m, pt_w: float, gt_dbi: float, gr_dbi: float,
                           freq_hz: float, efficiency: float = 1.0):
    """Pr = eta * Pt * Gt * Gr * lambda^2 / (4 pi d)^2; works on scalars and numpy arrays."""
    wavelength_m = SPEED_OF_LIGHT_M_S / freq_hz
    k = efficiency * pt_w * dbi_to_linear(gt_dbi) * dbi_to_linear(gr_dbi) * wavelength_m**2
    return k / (4.0 * math.pi * np.asarray(distance_m, dtype=np.float64)) ** 2


def harvest_power_table(mission) -> np.ndarray:
    """float64 [cells, n_ruavs]: power each rUAV receives while the charger hovers over each cell."""
    g = mission.grid
    rows = np.arange(g.rows * g.cols) // g.cols
    cols = np.arange(g.rows * g.cols) % g.cols
    table = np.empty((g.rows * g.cols, len(mission.ruav_cells)))
    for i, (r, c) in enumerate(mission.ruav_cells):
        dn = (rows - r) * g.cell_size_m
        de = (cols - c) * g.cell_size_m
        d = np.sqrt(dn**2 + de**2 + mission.radio.separation_m**2)
        table[:, i] = received_power_w(mission, d)
    return table


def received_power_w(mission, distance_m):
    """Received power for a mission's radio parameters at ``distance_m`` (scalar or array)."""
    r = mission.radio
    return friis_received_power_w(distance_m, r.pt_w, r.gt_dbi, r.gr_dbi, r.freq_hz, r.efficiency)
