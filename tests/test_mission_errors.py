"""Every config error of the issue: a UserError naming the file and the key; via the CLI exit 2, no traceback."""

from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from companion.core.errors import UserError
from companion.core.mission import load_mission

ROOT = Path(__file__).resolve().parents[1]
SCEN1 = ROOT / "mission_configs" / "scenario-1.yaml"
BASE = yaml.safe_load(SCEN1.read_text())


def _set(d: dict, dotted: str, value) -> None:
    *path, last = dotted.split(".")
    for k in path:
        d = d[k]
    d[last] = value


def _del(d: dict, dotted: str) -> None:
    *path, last = dotted.split(".")
    for k in path:
        d = d[k]
    del d[last]


def _write(tmp_path: Path, data, name="bad.yaml") -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return p


def _mutated(edit) -> dict:
    d = copy.deepcopy(BASE)
    edit(d)
    return d


# (id, edit of the scenario-1 dict, key the message must name, a word the message must hold)
CASES = [
    ("unknown-top", lambda d: d.update(speed=3), "speed", "unknown key"),
    ("unknown-nested", lambda d: _set(d, "grid.colour", "red"), "grid.colour", "unknown key"),
    ("unknown-in-ruav", lambda d: d["ruavs"][1].update(alt=3), "ruavs[1].alt", "unknown key"),
    ("missing-top", lambda d: _del(d, "battery"), "battery", "missing key"),
    ("missing-nested", lambda d: _del(d, "radio.pt_w"), "radio.pt_w", "missing key"),
    ("missing-step", lambda d: _del(d, "step_s"), "step_s", "missing key"),
    ("type-int", lambda d: _set(d, "grid.rows", "three"), "grid.rows", "integer"),
    ("type-float-int", lambda d: _set(d, "grid.rows", 3.0), "grid.rows", "integer"),
    ("type-float", lambda d: _set(d, "radio.pt_w", "35 W"), "radio.pt_w", "number"),
    ("type-yaml-exponent", lambda d: _set(d, "radio.freq_hz", "25.0e9"), "radio.freq_hz", "25.0e+9"),
    ("type-bool-not-number", lambda d: _set(d, "step_s", True), "step_s", "number"),
    ("type-section", lambda d: _set(d, "grid", [3, 3]), "grid", "mapping"),
    ("type-ruavs", lambda d: _set(d, "ruavs", 3), "ruavs", "list"),
    ("type-cell", lambda d: _set(d, "ruavs", [{"cell": [0]}]), "ruavs[0].cell", "two integers"),
    ("type-pair", lambda d: _set(d, "battery.init_range_wh", 60), "battery.init_range_wh", "two numbers"),
    ("zero-power", lambda d: _set(d, "radio.pt_w", 0.0), "radio.pt_w", "positive"),
    ("negative-power", lambda d: _set(d, "radio.pt_w", -35.0), "radio.pt_w", "positive"),
    ("zero-cell-size", lambda d: _set(d, "grid.cell_size_m", 0), "grid.cell_size_m", "positive"),
    ("negative-cell-size", lambda d: _set(d, "grid.cell_size_m", -10.0), "grid.cell_size_m", "positive"),
    ("zero-step", lambda d: _set(d, "step_s", 0), "step_s", "positive"),
    ("negative-step", lambda d: _set(d, "step_s", -20.0), "step_s", "positive"),
    ("ruav-outside-row", lambda d: _set(d, "ruavs", [{"cell": [3, 0]}, {"cell": [0, 2]}, {"cell": [2, 1]}]),
     "ruavs[0].cell", "outside"),
    ("ruav-outside-negative", lambda d: _set(d, "ruavs", [{"cell": [0, 0]}, {"cell": [0, -1]}, {"cell": [2, 1]}]),
     "ruavs[1].cell", "outside"),
    ("two-ruavs-one-cell", lambda d: _set(d, "ruavs", [{"cell": [0, 0]}, {"cell": [0, 2]}, {"cell": [0, 0]}]),
     "ruavs[2].cell", "one rUAV per cell"),
    ("reserve-eq-capacity",
     lambda d: (_set(d, "battery.reserve_wh", 100.0), _set(d, "battery.init_range_wh", [100, 100])),
     "battery.reserve_wh", "below"),
    ("reserve-gt-capacity", lambda d: _set(d, "battery.reserve_wh", 150.0), "battery.reserve_wh", "below"),
    ("init-below-reserve", lambda d: _set(d, "battery.init_range_wh", [10.0, 100.0]), "battery.init_range_wh",
     "reserve"),
    ("init-above-capacity", lambda d: _set(d, "battery.init_range_wh", [60.0, 120.0]), "battery.init_range_wh",
     "capacity"),
    ("init-reversed", lambda d: _set(d, "battery.init_range_wh", [90.0, 60.0]), "battery.init_range_wh", "low"),
    # Pr overhead = 3.187203 W at 35 W; at 600 W: 3.187203 * 600/35 = 54.6 W >= 50 W
    ("max-pr-ge-consumption", lambda d: _set(d, "radio.pt_w", 600.0), "radio.pt_w", "never ends"),
    # or a lower consumption: 3 W < 3.187 W
    ("consumption-below-pr", lambda d: _set(d, "battery.consumption_w", 3.0), "radio.pt_w", "consumption"),
]


@pytest.mark.parametrize("edit, key, word", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_config_error_names_file_and_key(tmp_path, edit, key, word):
    path = _write(tmp_path, _mutated(edit))
    with pytest.raises(UserError) as exc:
        load_mission(path)
    msg = str(exc.value)
    assert str(path) in msg
    assert f"{key}:" in msg, msg
    assert word in msg, msg


def test_base_config_loads_and_near_limit_is_fine(tmp_path):
    assert load_mission(_write(tmp_path, BASE)).n_ruavs == 3
    # 500 W: overhead Pr = 3.187203 * 500 / 35 = 45.5 W < 50 W -> still valid
    load_mission(_write(tmp_path, _mutated(lambda d: _set(d, "radio.pt_w", 500.0)), "ok.yaml"))


def test_file_level_errors(tmp_path):
    with pytest.raises(UserError, match="not found"):
        load_mission(tmp_path / "nope.yaml")
    bad = _write(tmp_path, "grid: [unclosed\n", "broken.yaml")
    with pytest.raises(UserError, match="not valid YAML") as e:
        load_mission(bad)
    assert str(bad) in str(e.value)
    with pytest.raises(UserError, match="mapping"):
        load_mission(_write(tmp_path, "- 1\n- 2\n", "list.yaml"))


def _simulate(mission_path: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "sim.cli", "simulate", "--mission", str(mission_path), "--policy", "random",
         "--batteries", "80,70,90", "--start-cell", "1,1"],
        check=False, capture_output=True, text=True, timeout=60, cwd=ROOT)


@pytest.mark.parametrize("case_id", ["unknown-nested", "missing-nested", "type-float", "zero-step",
                                     "two-ruavs-one-cell", "max-pr-ge-consumption"])
def test_cli_config_error_exit_2_no_traceback(tmp_path, case_id):
    edit, key, _ = next(c[1:] for c in CASES if c[0] == case_id)
    path = _write(tmp_path, _mutated(edit))
    r = _simulate(path)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    assert str(path) in r.stderr and key in r.stderr
    assert r.stdout == ""


def test_cli_missing_mission_file(tmp_path):
    r = _simulate(tmp_path / "absent.yaml")
    assert r.returncode == 2 and "Traceback" not in r.stderr and "not found" in r.stderr
