"""The optional ``hover_error`` and ``transit`` mission sections: validation, the model's power
tables, the reference step, the log tool (``tuav hover-error``).

docs/model.md, "Hover error" and "Transit": with them the model's power is E[Pr] over the charger's
measured hover offsets, and a step that starts with a hop loses / keeps the measured seconds;
without them every number is today's, bit for bit.
"""

from __future__ import annotations

import copy
import json
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from companion.core.errors import UserError
from companion.core.mission import HoverError, Transit, load_mission, mission_from_dict
from companion.core.power import harvest_power_table, received_power_w
from companion.mavlink import mavlink
from sim.e2e.hover_error_log import format_block, hover_error_figures, measure, measure_hops, transit_figures
from sim.engine.kernels import kernel_args
from sim.model import reference as model
from sim.model.episode import simulate_episode
from sim.model.hover_power import expected_harvest_power_table

ROOT = Path(__file__).resolve().parents[1]
SCEN1 = ROOT / "mission_configs" / "scenario-1.yaml"
PX4_VARIANT = ROOT / "mission_configs" / "scenario-1-px4-sih.yaml"
ARDU_VARIANT = ROOT / "mission_configs" / "scenario-1-arducopter-sitl.yaml"
BASE = yaml.safe_load(SCEN1.read_text())
POLICY = str(ROOT / "policies" / "scenario-1.npz")
PX4_LIKE = HoverError(horizontal_rms_m=0.43, vertical_sd_m=0.14, vertical_mean_m=0.03)


def _with(**block) -> dict:
    d = copy.deepcopy(BASE)
    d["hover_error"] = block
    return d


def _transit(**block) -> dict:
    d = copy.deepcopy(BASE)
    d["transit"] = {"orthogonal_lost_s": 2.0, "orthogonal_kept_s": 0.8, "diagonal_lost_s": 3.0,
                    "diagonal_kept_s": 0.7, **block}
    return d


def test_absent_hover_error_leaves_the_power_table_bit_for_bit():
    m = load_mission(SCEN1)
    assert m.hover_error is None
    assert np.array_equal(model.model_arrays(m).harvest_w, harvest_power_table(m))
    as_null = mission_from_dict({**copy.deepcopy(BASE), "hover_error": None}, "null.yaml")
    assert as_null.hover_error is None
    assert np.array_equal(model.model_arrays(as_null).harvest_w, harvest_power_table(m))
    assert "hover_error" not in m.to_dict() and "transit" not in m.to_dict()  # its config stays as it was
    assert model.model_arrays(m).step_power_w is None


def test_zero_hover_error_is_the_nominal_table():
    m = load_mission(SCEN1).replace(hover_error=HoverError(0.0, 0.0))
    np.testing.assert_allclose(expected_harvest_power_table(m), harvest_power_table(m), rtol=1e-12)


@pytest.mark.parametrize("he", [PX4_LIKE, HoverError(0.25, 0.2, -0.1), HoverError(0.05, 0.01, 0.0)])
def test_quadrature_matches_a_monte_carlo_expectation(he):
    m = load_mission(SCEN1).replace(hover_error=he)
    table = expected_harvest_power_table(m)
    rng = np.random.default_rng(np.random.SeedSequence(7))
    n = 400_000
    en, ee = rng.normal(0.0, he.horizontal_rms_m / np.sqrt(2.0), (2, n))
    ez = rng.normal(he.vertical_mean_m, he.vertical_sd_m, n)
    h = m.radio.separation_m
    for cell, i in [(0, 0), (1, 0), (4, 2), (7, 2), (8, 1)]:
        r, c = divmod(cell, m.grid.cols)
        rr, rc = m.ruav_cells[i]
        dn, de = (r - rr) * m.grid.cell_size_m + en, (c - rc) * m.grid.cell_size_m + ee
        mc = received_power_w(m, np.maximum(np.sqrt(dn**2 + de**2 + (h + ez) ** 2), h)).mean()
        assert table[cell, i] == pytest.approx(mc, rel=0.006), (cell, i)


def test_hover_error_lowers_the_overhead_power_and_the_predicted_harvest():
    plain = load_mission(SCEN1)
    px4 = load_mission(PX4_VARIANT)
    assert px4.name == plain.name and px4.fingerprint() == plain.fingerprint()  # the shipped policy flies it
    ratio = model.model_arrays(px4).harvest_w[0, 0] / model.model_arrays(plain).harvest_w[0, 0]
    assert 0.70 < ratio < 0.90  # ~0.43 m RMS at h = 1 m
    higher = plain.replace(hover_error=HoverError(0.0, 0.05, 0.1))
    lower = plain.replace(hover_error=HoverError(0.0, 0.05, -0.1))
    assert model.model_arrays(higher).harvest_w[0, 0] < harvest_power_table(plain)[0, 0]
    # the distance is floored at h, like the emulator's: hovering low gains at most the overhead power
    assert model.model_arrays(lower).harvest_w[0, 0] <= harvest_power_table(plain)[0, 0] * (1 + 1e-12)
    b = [22.5, 21.5, 23.5]
    a = simulate_episode(plain, POLICY, b, (0, 0))
    e = simulate_episode(px4, POLICY, b, (0, 0))
    assert e["harvested_wh_total"] < 0.9 * a["harvested_wh_total"]
    assert [x["action"] for x in e["steps"]][:5] == [x["action"] for x in a["steps"]][:5]


def test_hover_error_and_transit_round_trip_through_to_dict():
    px4 = load_mission(PX4_VARIANT)
    again = mission_from_dict(px4.to_dict(), "again.yaml")
    assert again.hover_error == px4.hover_error and again.transit == px4.transit is not None


def test_transit_step_power_is_the_formula_and_hover_is_unchanged():
    tr = Transit(orthogonal_lost_s=2.0, orthogonal_kept_s=0.8, diagonal_lost_s=3.0, diagonal_kept_s=0.7)
    m = load_mission(SCEN1).replace(transit=tr)
    arr = model.model_arrays(m)
    p, t = arr.harvest_w, m.step_s
    np.testing.assert_array_equal(arr.step_power_w[4, 4], p[4])  # hover: the cell's power
    # cell 0 -> 1 (east, orthogonal), cell 0 -> 4 (north-east, diagonal)
    np.testing.assert_allclose(arr.step_power_w[0, 5], ((t - 2.0) * p[1] + 0.8 * p[0]) / t)
    np.testing.assert_allclose(arr.step_power_w[0, 8], ((t - 3.0) * p[4] + 0.7 * p[0]) / t)
    assert np.all(arr.step_power_w[0, 0] == 0.0)  # south-west of cell 0: unavailable


def test_transit_lowers_the_harvest_of_a_policy_that_moves_and_the_engine_refuses_it():
    plain = load_mission(ROOT / "mission_configs" / "scenario-2.yaml")
    moved = plain.replace(transit=Transit(2.0, 0.8, 3.0, 0.7))
    pol = str(ROOT / "policies" / "scenario-2.npz")
    b = [23.0, 22.0, 22.5]
    a, e = simulate_episode(plain, pol, b, (0, 0)), simulate_episode(moved, pol, b, (0, 0))
    moves = sum(st["action"] != 4 for st in a["steps"])
    assert moves >= len(a["steps"]) // 2  # scenario-2's policy hops almost every step
    assert e["harvested_wh_total"] < 0.95 * a["harvested_wh_total"]
    with pytest.raises(UserError, match="transit"):
        kernel_args(model.model_arrays(moved))
    # a hover error alone: the engine takes it
    kernel_args(model.model_arrays(load_mission(PX4_VARIANT).replace(transit=None)))


BAD = [
    (_with(horizontal_rms_m=0.3), "hover_error.vertical_sd_m", "missing key"),
    (_with(horizontal_rms_m=0.3, vertical_sd_m=0.1, radius=2), "hover_error.radius", "unknown key"),
    (_with(horizontal_rms_m=-0.3, vertical_sd_m=0.1), "hover_error.horizontal_rms_m", ">= 0.0"),
    (_with(horizontal_rms_m="0.3 m", vertical_sd_m=0.1), "hover_error.horizontal_rms_m", "number"),
    (_with(horizontal_rms_m=6.0, vertical_sd_m=0.1), "hover_error.horizontal_rms_m", "half a cell"),
    (_with(horizontal_rms_m=0.3, vertical_sd_m=0.3, vertical_mean_m=0.2), "hover_error.vertical_sd_m",
     "radio.separation_m"),
    ({**copy.deepcopy(BASE), "hover_error": [0.3, 0.1]}, "hover_error", "mapping"),
    ({**_with(horizontal_rms_m=0.3, vertical_sd_m=0.1), "chargers": {"count": 2}}, "hover_error", "one charger"),
    (_transit(diagonal_lost_s=25.0), "transit.diagonal_lost_s", "longer than the step"),
    (_transit(orthogonal_kept_s=2.5), "transit.orthogonal_kept_s", "more than orthogonal_lost_s"),
    (_transit(diagonal_kept_s=-1.0), "transit.diagonal_kept_s", ">= 0.0"),
    ({k: v for k, v in _transit().items()} | {"transit": {"orthogonal_lost_s": 1.0}}, "transit.orthogonal_kept_s",
     "missing key"),
    ({**_transit(), "chargers": {"count": 2}}, "transit", "one charger"),
]


@pytest.mark.parametrize(("data", "key", "word"), BAD, ids=[f"{k}-{w}" for _, k, w in BAD])
def test_bad_hover_error_is_one_clear_error(data, key, word):
    with pytest.raises(UserError) as ei:
        mission_from_dict(data, "bad.yaml")
    msg = str(ei.value)
    assert msg.startswith(f"bad.yaml: {key}:") and word in msg, msg


def test_bad_hover_error_via_the_cli_exits_2_without_traceback(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(_with(horizontal_rms_m=0.3)))
    r = subprocess.run([sys.executable, "-m", "sim.cli", "simulate", "--mission", str(p), "--policy", "static",
                        "--batteries", "80,70,90", "--start-cell", "0,0"], cwd=ROOT, capture_output=True,
                       text=True, timeout=60, check=False)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == [
        f"tuav simulate: error: {p}: hover_error.vertical_sd_m: missing key"]


# ---------------------------------------------------------------- the log tool, on a synthetic flight log


def _synthetic_log(d: Path, offset=(0.3, -0.4, -0.1), transit_s=3.0) -> None:
    """Two setpoints 20 s apart; the vehicle is 5 m off for ``transit_s`` after each change, then
    hovers at ``offset`` (north, east, down) from its setpoint; LOCAL_POSITION_NED at 10 Hz."""
    d.mkdir()
    sps = [(5.0, 5.0, -11.0), (15.0, 5.0, -11.0), (15.0, 5.0, -11.0)]
    recs = [{"type": "event", "event": "episode_start", "t_vehicle_s": 10.0}]
    recs += [{"type": "decision", "k": k, "t_vehicle_s": 10.0 + 20.0 * k, "setpoint_ned": list(sp)}
             for k, sp in enumerate(sps)]
    recs.append({"type": "event", "event": "ruav_left", "t_vehicle_s": 70.0})
    (d / "flight_log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out = bytearray()
    for j in range(90, 720):  # 9 s .. 72 s
        t = j / 10.0
        k = min(2, max(0, int((t - 10.0) // 20.0)))
        sp = sps[k]
        changed_at = 10.0 + 20.0 * (1 if k >= 1 else 0)
        far = t - changed_at < transit_s
        n, e, z = (sp[0] - 5.0, sp[1], sp[2]) if far else (sp[0] + offset[0], sp[1] + offset[1], sp[2] + offset[2])
        frame = mav.local_position_ned_encode(int(t * 1000), n, e, z, 0, 0, 0).pack(mav)
        out += struct.pack(">Q", int(1.7e15 + t * 1e6)) + frame
    (d / "flight.tlog").write_bytes(bytes(out))


def test_hover_offsets_from_a_flight_log_skip_the_hops(tmp_path):
    _synthetic_log(tmp_path / "log")
    off = measure([tmp_path / "log"], settle_s=5.0)  # the synthetic hover settles after 3 s
    f = hover_error_figures(off)
    assert f["horizontal_rms_m"] == pytest.approx(0.5, abs=1e-4)
    assert f["vertical_mean_m"] == pytest.approx(0.1, abs=1e-4)  # z 0.1 m more negative: 0.1 m above
    assert f["vertical_sd_m"] == pytest.approx(0.0, abs=1e-4)
    assert off.episode_s == pytest.approx(60.0)
    with_hops = hover_error_figures(measure([tmp_path / "log"], settle_s=0.0))
    assert with_hops["horizontal_rms_m"] > 1.0  # the 5 m hop counted as hover error


def test_hops_from_a_flight_log_are_power_weighted_seconds(tmp_path):
    _synthetic_log(tmp_path / "log", offset=(0.0, 0.0, 0.0))
    mission = load_mission(SCEN1)
    hops = measure_hops([tmp_path / "log"], mission)
    # one orthogonal hop (5,5) -> (15,5) in a 20 s step: 3 s at 5 m from both setpoints (h^2 / (5^2 + h^2)
    # of the overhead power each), then 17 s exactly over the new one (10 m from the old)
    assert len(hops.lost_s["orthogonal"]) == 1 and not hops.lost_s["diagonal"]
    mid, far = 1.0 / 26.0, 1.0 / 101.0
    # (to within the trapezoid's half sample, 0.05 s, at the jump back over the new cell)
    assert hops.kept_s["orthogonal"][0] == pytest.approx(3.0 * mid + 17.0 * far, abs=0.06)
    assert hops.lost_s["orthogonal"][0] == pytest.approx(20.0 - (3.0 * mid + 17.0), abs=0.06)
    f = transit_figures(hops)
    assert f["diagonal_lost_s"] == f["orthogonal_lost_s"]  # no diagonal hop: the orthogonal figures


def test_hover_error_cli_prints_a_block_a_mission_loads(tmp_path):
    _synthetic_log(tmp_path / "log")
    r = subprocess.run([sys.executable, "-m", "sim.cli", "hover-error", str(tmp_path / "log"), "--label", "synthetic",
                        "--mission", str(SCEN1), "--settle-s", "5"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == 0, r.stderr
    blocks = yaml.safe_load(r.stdout)
    m = mission_from_dict({**copy.deepcopy(BASE), **blocks}, "with-blocks.yaml")
    assert m.hover_error.measured_on == "synthetic" and m.hover_error.horizontal_rms_m == pytest.approx(0.5)
    assert m.transit.orthogonal_lost_s > 2.0
    assert r.stdout.startswith(format_block(measure([tmp_path / "log"], 5.0), "synthetic"))
    bad = subprocess.run([sys.executable, "-m", "sim.cli", "hover-error", str(tmp_path / "nothing"), "--mission",
                          str(SCEN1)], cwd=ROOT, capture_output=True, text=True, timeout=60, check=False)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and "not a directory" in bad.stderr
