"""The expected harvest power over the charger's hover error (docs/model.md, "Hover error", (D)).

A real autopilot does not hold the charger exactly on its cell setpoint (PX4 SIH: ~0.3 m off
horizontally), and at h = 1 m the Friis power is sensitive to that. With a mission's
``hover_error`` the model's power table holds, for each charger cell and rUAV, the expectation

    E[Pr] = E[ K / max(h^2, (dn + en)^2 + (de + ee)^2 + (h + ez)^2) ],   K = eta Pt Gt Gr (lambda / 4 pi)^2

over offsets en, ee ~ N(0, s^2) with s = horizontal_rms_m / sqrt(2), and ez ~ N(vertical_mean_m,
vertical_sd_m^2), independent; computed by Gauss-Hermite quadrature (deterministic, no random
stream). The distance is floored at h, as the rUAV emulator floors it (the model's charger is never
closer than h): a charger hovering low does not gain the unbounded Friis power of a closer one.
The engine and the reference step use that table as they would the nominal one.
"""

from __future__ import annotations

import math

import numpy as np

from companion.core.power import harvest_power_table, received_power_w

# Nodes per axis: 24 agree with a 2 x 10^6-sample Monte Carlo to ~0.1 % at the measured offsets
# (tests/test_hover_error.py); the floor's kink costs the quadrature a little of its usual accuracy.
QUADRATURE_NODES = 24


def _normal_nodes(mean: float, sd: float) -> tuple[np.ndarray, np.ndarray]:
    """Points and weights (summing to 1) of a normal distribution for Gauss-Hermite quadrature."""
    x, w = np.polynomial.hermite_e.hermegauss(QUADRATURE_NODES)  # weight exp(-x^2 / 2)
    return mean + sd * x, w / math.sqrt(2.0 * math.pi)


def overhead_factor(he, h: float) -> float:
    """E[Pr] / Pr directly over an rUAV, for a hover error ``he`` at separation ``h``."""
    s = he.horizontal_rms_m / math.sqrt(2.0)
    xh, wh = _normal_nodes(0.0, s)
    xv, wv = _normal_nodes(he.vertical_mean_m, he.vertical_sd_m)
    d2 = xh[:, None, None] ** 2 + xh[None, :, None] ** 2 + ((h + xv) ** 2)[None, None, :]
    weight = wh[:, None, None] * wh[None, :, None] * wv[None, None, :]
    return float((weight * h**2 / np.maximum(d2, h**2)).sum())


def expected_harvest_power_table(mission) -> np.ndarray:
    """float64 [cells, n_ruavs]: E[Pr] over the mission's hover error; the nominal table without one."""
    he = mission.hover_error
    if he is None:
        return harvest_power_table(mission)
    g = mission.grid
    h = mission.radio.separation_m
    s = he.horizontal_rms_m / math.sqrt(2.0)
    xh, wh = _normal_nodes(0.0, s)
    xv, wv = _normal_nodes(he.vertical_mean_m, he.vertical_sd_m)
    rows = np.arange(g.n_cells) // g.cols
    cols = np.arange(g.n_cells) % g.cols
    # [cells, node_n, node_e, node_z]
    weight = wh[:, None, None] * wh[None, :, None] * wv[None, None, :]
    vertical2 = ((h + xv) ** 2)[None, None, None, :]
    table = np.empty((g.n_cells, mission.n_ruavs))
    for i, (r, c) in enumerate(mission.ruav_cells):
        dn = ((rows - r) * g.cell_size_m)[:, None, None, None] + xh[None, :, None, None]
        de = ((cols - c) * g.cell_size_m)[:, None, None, None] + xh[None, None, :, None]
        pr = received_power_w(mission, np.maximum(np.sqrt(dn**2 + de**2 + vertical2), h))
        table[:, i] = (pr * weight[None]).sum(axis=(1, 2, 3))
    return table
