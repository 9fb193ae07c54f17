"""Fleet keys of the mission schema (docs/model.md, "Fleets"): the shipped fleet missions load, every bad
value is one UserError naming the file and the dotted key, and a one-charger static mission keeps
today's fingerprint and config."""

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
CONFIGS = ROOT / "mission_configs"
FLEET = yaml.safe_load((CONFIGS / "fleet-2x6.yaml").read_text())
MOBILE = yaml.safe_load((CONFIGS / "mobile-5x5.yaml").read_text())


def _write(tmp_path: Path, data, name="bad.yaml") -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data))
    return p


def _edit(base: dict, fn) -> dict:
    d = copy.deepcopy(base)
    fn(d)
    return d


def test_shipped_fleet_missions_load():
    fleet = load_mission(CONFIGS / "fleet-2x6.yaml")
    assert (fleet.n_chargers, fleet.n_ruavs, fleet.grid.n_cells) == (2, 6, 16)
    city = load_mission(CONFIGS / "city-10x10.yaml")
    assert (city.n_chargers, city.n_ruavs) == (3, 20)
    assert [r * 10 + c for r, c in city.ruav_cells] == [4, 6, 7, 8, 9, 11, 12, 19, 27, 30, 41, 46, 50, 53, 55,
                                                        64, 68, 70, 74, 83]
    mobile = load_mission(CONFIGS / "mobile-5x5.yaml")
    kinds = [mobile.mobility(i).kind for i in range(4)]
    assert kinds == ["path", "path", "random_walk", "static"]
    assert mobile.mobility(0).every == 3 and len(mobile.mobility(0).path) == 6 and mobile.mobility(2).p == 0.1
    pair = load_mission(CONFIGS / "pair-3x3-dropout.yaml")
    assert pair.chargers.dropout_steps == (None, 90)
    for m in (fleet, city, mobile, pair):  # the paper's physics, as scenario-1
        s1 = load_mission(CONFIGS / "scenario-1.yaml")
        assert (m.radio, m.battery, m.step_s, m.reward) == (s1.radio, s1.battery, s1.step_s, s1.reward)


def test_one_charger_static_keeps_todays_fingerprint_and_config():
    s1 = load_mission(CONFIGS / "scenario-1.yaml")
    assert s1.is_paper_shaped
    assert set(s1.fingerprint()) == {"grid", "cell_size_m", "ruav_cells", "levels", "capacity_wh", "reserve_wh",
                                     "step_s"}
    assert "chargers" not in s1.to_dict()
    # An explicit one-charger section with static rUAVs is the same mission.
    d = yaml.safe_load((CONFIGS / "scenario-1.yaml").read_text())
    d["chargers"] = {"count": 1}
    d["ruavs"][0]["mobility"] = "static"
    from companion.core.mission import mission_from_dict
    same = mission_from_dict(d, "<explicit>")
    assert same.fingerprint() == s1.fingerprint() and same.to_dict() == s1.to_dict()
    # Fleet missions carry what makes a policy theirs.
    assert load_mission(CONFIGS / "fleet-2x6.yaml").fingerprint()["chargers"] == 2
    assert "mobility" in load_mission(CONFIGS / "mobile-5x5.yaml").fingerprint()


def _set_ruav(i, **kv):
    def fn(d):
        d["ruavs"][i].update(kv)
    return fn


def _drop_ruav_key(i, key):
    def fn(d):
        del d["ruavs"][i][key]
    return fn


# (id, base, edit, key the message must name, a word the message must hold)
CASES = [
    ("count-type", FLEET, lambda d: d["chargers"].update(count="two"), "chargers.count", "integer"),
    ("count-zero", FLEET, lambda d: d["chargers"].update(count=0), "chargers.count", "positive"),
    ("count-too-many", FLEET, lambda d: d["chargers"].update(count=17), "chargers.count", "do not fit"),
    ("chargers-unknown", FLEET, lambda d: d["chargers"].update(speed=3), "chargers.speed", "unknown key"),
    ("start-cells-count", FLEET, lambda d: d["chargers"].update(start_cells=[[0, 0]]), "chargers.start_cells",
     "expected 2"),
    ("start-cells-type", FLEET, lambda d: d["chargers"].update(start_cells=[0, 0]), "chargers.start_cells",
     "[row, col]"),
    ("start-cells-off-grid", FLEET, lambda d: d["chargers"].update(start_cells=[[0, 0], [4, 0]]),
     "chargers.start_cells[1]", "outside"),
    ("start-cells-shared", FLEET, lambda d: d["chargers"].update(start_cells=[[1, 1], [1, 1]]),
     "chargers.start_cells[1]", "distinct"),
    ("static-cells-count", FLEET, lambda d: d["chargers"].update(static_cells=[[1, 1], [2, 2], [0, 1]]),
     "chargers.static_cells", "expected 2"),
    ("dwell-zero", FLEET, lambda d: d["chargers"].update(tour_dwell=0), "chargers.tour_dwell", "positive"),
    ("dropout-count", FLEET, lambda d: d["chargers"].update(dropout_steps=[3]), "chargers.dropout_steps",
     "expected 2"),
    ("dropout-negative", FLEET, lambda d: d["chargers"].update(dropout_steps=[None, -1]), "chargers.dropout_steps",
     "step numbers"),
    ("fleet-deployment-start", FLEET, lambda d: d["deployment"].update(start_cell=[0, 0]), "deployment.start_cell",
     "chargers.start_cells"),
    ("mobility-unknown", MOBILE, _set_ruav(3, mobility="teleport"), "ruavs[3].mobility", "static, path, random_walk"),
    ("path-missing", MOBILE, _drop_ruav_key(0, "path"), "ruavs[0].path", "missing key"),
    ("every-missing", MOBILE, _drop_ruav_key(1, "every"), "ruavs[1].every", "missing key"),
    ("every-zero", MOBILE, _set_ruav(0, every=0), "ruavs[0].every", "positive"),
    ("path-off-grid", MOBILE, _set_ruav(1, path=[[4, 4], [4, 5]]), "ruavs[1].path[1]", "outside"),
    ("path-jump", MOBILE, _set_ruav(1, path=[[4, 4], [2, 4], [3, 4]]), "ruavs[1].path[0]", "neighbouring"),
    ("path-wrong-start", MOBILE, _set_ruav(1, path=[[3, 4], [4, 4]]), "ruavs[1].path", "must start"),
    ("p-for-path", MOBILE, _set_ruav(0, p=0.5), "ruavs[0].p", "only for mobility random_walk"),
    ("path-for-static", MOBILE, _set_ruav(3, every=2), "ruavs[3].every", "only for mobility path"),
    ("p-out-of-range", MOBILE, _set_ruav(2, p=1.5), "ruavs[2].p", "<= 1.0"),
    ("p-missing", MOBILE, _drop_ruav_key(2, "p"), "ruavs[2].p", "missing key"),
    # 35 W: overhead 3.1872 W, plus a second charger one cell away 3.2188 W; at 546 W: 49.73 W alone, 50.21 W summed
    ("summed-power-never-ends", FLEET, lambda d: d["radio"].update(pt_w=546.0), "radio.pt_w", "2 chargers"),
]


@pytest.mark.parametrize("base, edit, key, word", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_fleet_config_error_names_file_and_key(tmp_path, base, edit, key, word):
    path = _write(tmp_path, _edit(base, edit))
    with pytest.raises(UserError) as exc:
        load_mission(path)
    msg = str(exc.value)
    assert str(path) in msg
    assert f"{key}:" in msg, msg
    assert word in msg, msg


def test_summed_power_limit_is_the_fleet_one(tmp_path):
    # 546 W: one charger overhead gives 3.1872 * 546/35 = 49.7 W < 50 W (fine alone), two chargers do not.
    one = _edit(FLEET, lambda d: (d["radio"].update(pt_w=546.0), d["chargers"].update(count=1)))
    assert load_mission(_write(tmp_path, one, "one.yaml")).n_chargers == 1


def test_cli_fleet_config_error_exit_2(tmp_path):
    path = _write(tmp_path, _edit(MOBILE, _set_ruav(1, path=[[4, 4], [2, 4]])))
    r = subprocess.run([sys.executable, "-m", "sim.cli", "evaluate", "--mission", str(path), "--policy", "random"],
                       check=False, capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert str(path) in r.stderr and "ruavs[1].path[0]" in r.stderr


def test_companion_refuses_fleet_missions(capsys):
    from sim.cli import main

    rc = main(["companion", "--policy", str(ROOT / "policies" / "scenario-1.npz"), "--mission",
               str(CONFIGS / "fleet-2x6.yaml"), "--autopilot", "udpin:127.0.0.1:14999",
               "--ruav-link", "udpin:127.0.0.1:14998"])
    err = capsys.readouterr().err
    assert rc == 2 and "fleet mission (chargers: 2" in err and "offline only" in err
