"""``tuav simulate`` and ``sim.model.episode.simulate_episode``: one episode from given initial conditions."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from companion.core import grid
from companion.core.errors import UserError
from companion.core.mission import load_mission
from companion.core.policy_file import save_policy
from sim.cli import main
from sim.model.episode import simulate_episode

ROOT = Path(__file__).resolve().parents[1]
SCEN1_PATH = ROOT / "mission_configs" / "scenario-1.yaml"
SCEN1 = load_mission(SCEN1_PATH)
BAT = [80.0, 70.0, 90.0]


def _cli_json(capsys, *args) -> dict:
    rc = main(["simulate", "--mission", str(SCEN1_PATH), "--json", *args])
    out = capsys.readouterr().out
    assert rc == 0
    return json.loads(out)


def test_json_fields(capsys):
    d = _cli_json(capsys, "--policy", "random", "--batteries", "80,70,90", "--start-cell", "1,1", "--seed", "3")
    assert len(d["flying_time_min"]) == 3 and d["n_steps"] == len(d["steps"]) > 0
    st = d["steps"][0]
    assert set(st) >= {"t_s", "cell", "action", "battery_wh", "harvested_wh", "reward"}
    assert st["t_s"] == 0.0 and d["steps"][1]["t_s"] == 20.0
    assert len(st["battery_wh"]) == 3 and len(st["harvested_wh"]) == 3
    # the first action is taken from the start cell 4 (1,1) and leads to the cell held for the step
    assert grid.apply_action(4, st["action"], 3, 3) == st["cell"]
    # same dict from the Python API
    assert d == simulate_episode(SCEN1, "random", BAT, (1, 1), seed=3)


def test_no_charge_matches_hand_values():
    # (B - R) / Pc: (80-20)/50 h = 72 min, (70-20)/50 h = 60 min, (90-20)/50 h = 84 min
    d = simulate_episode(SCEN1, "no-charge", BAT, (0, 0))
    assert d["flying_time_min"] == pytest.approx([72.0, 60.0, 84.0], abs=1e-9)
    assert d["harvested_wh_total"] == 0.0
    # the last rUAV leaves in step floor(84*60/20) = 252 (0-based) -> 253 steps
    assert d["n_steps"] == 253


def test_static_starts_in_centre_and_says_so(capsys):
    d = simulate_episode(SCEN1, "static", BAT, (0, 1))
    assert d["start_cell"] == [1, 1] and d["start_cell_ignored"]
    assert {s["cell"] for s in d["steps"]} == {4} and {s["action"] for s in d["steps"]} == {grid.HOVER}
    assert not simulate_episode(SCEN1, "static", BAT, (1, 1))["start_cell_ignored"]
    rc = main(["simulate", "--mission", str(SCEN1_PATH), "--policy", "static", "--batteries", "80,70,90",
               "--start-cell", "0,1"])
    cap = capsys.readouterr()
    assert rc == 0 and "ignored" in cap.out and "ignored" in cap.err


def test_oracle_first_moves():
    # rUAV 2 (90 Wh, cell (2,1)) has the most battery: from (1,1) go north (a = 7), then hover
    d = simulate_episode(SCEN1, "oracle", BAT, (1, 1))
    assert d["steps"][0]["action"] == 7 and d["steps"][0]["cell"] == 7
    assert d["steps"][1]["action"] == grid.HOVER
    assert d["mean_flying_time_min"] > simulate_episode(SCEN1, "no-charge", BAT, (1, 1))["mean_flying_time_min"]


def test_random_is_seeded_and_legal():
    a = simulate_episode(SCEN1, "random", BAT, (0, 0), seed=1)
    assert a == simulate_episode(SCEN1, "random", BAT, (0, 0), seed=1)
    b = simulate_episode(SCEN1, "random", BAT, (0, 0), seed=2)
    assert [s["action"] for s in a["steps"]] != [s["action"] for s in b["steps"]]
    cell = 0
    for s in a["steps"]:  # every action available where it was taken
        assert grid.action_mask(cell, 3, 3)[s["action"]] == 1
        cell = s["cell"]


def test_policy_file_greedy(tmp_path, capsys):
    # Q prefers east (5) everywhere; at the east edge 5 is unavailable and the rest tie at 0 -> hover.
    q = np.zeros((SCEN1.n_states, 9))
    q[:, 5] = 1.0
    p = save_policy(tmp_path / "east.npz", q, SCEN1, {"protocol": "test", "seed": 0})
    d = _cli_json(capsys, "--policy", str(p), "--batteries", "80,70,90", "--start-cell", "1,0")
    assert [s["cell"] for s in d["steps"][:4]] == [4, 5, 5, 5]
    assert [s["action"] for s in d["steps"][:4]] == [5, 5, 4, 4]
    assert d["policy"] == str(p)
    assert simulate_episode(SCEN1, q, BAT, (1, 0))["flying_time_min"] == d["flying_time_min"]


def test_steps_are_consistent():
    d = simulate_episode(SCEN1, "oracle", BAT, (0, 0))
    assert d["harvested_wh_total"] == pytest.approx(sum(sum(s["harvested_wh"]) for s in d["steps"]))
    # reward = mu * harvested + nu * number leaving, step by step
    for s in d["steps"]:
        assert s["reward"] == pytest.approx(100 * sum(s["harvested_wh"]) - 50 * len(s["left"]))
    left = sorted(i for s in d["steps"] for i in s["left"])
    assert left == [0, 1, 2]
    # flying time of each rUAV lies inside the step it left in
    for s in d["steps"]:
        for i in s["left"]:
            assert s["t_s"] <= d["flying_time_min"][i] * 60 <= s["t_s"] + 20


def test_table_output(capsys):
    rc = main(["simulate", "--mission", str(SCEN1_PATH), "--policy", "oracle", "--batteries", "80,70,90",
               "--start-cell", "1,1"])
    out = capsys.readouterr().out
    assert rc == 0 and "flying time (min)" in out and "hover" in out and "rUAV 2" in out


@pytest.mark.parametrize("args, words", [
    (["--policy", "random", "--batteries", "80,70", "--start-cell", "1,1"], ["expected 3 values"]),
    (["--policy", "random", "--batteries", "80,70,90,50", "--start-cell", "1,1"], ["expected 3 values"]),
    (["--policy", "random", "--batteries", "80,10,90", "--start-cell", "1,1"], ["rUAV 1", "10.0 Wh"]),
    (["--policy", "random", "--batteries", "80,70,120", "--start-cell", "1,1"], ["rUAV 2", "capacity"]),
    (["--policy", "random", "--batteries", "80,x,90", "--start-cell", "1,1"], ["--batteries"]),
    (["--policy", "random", "--batteries", "80,70,nan", "--start-cell", "1,1"], ["rUAV 2"]),
    (["--policy", "random", "--batteries", "80,70,90", "--start-cell", "3,1"], ["outside the 3 x 3 grid"]),
    (["--policy", "random", "--batteries", "80,70,90", "--start-cell", "1"], ["--start-cell", "row,col"]),
    (["--policy", "random", "--batteries", "80,70,90", "--start-cell", "a,b"], ["--start-cell"]),
    (["--policy", "greedy", "--batteries", "80,70,90", "--start-cell", "1,1"], ["neither a policy file"]),
    (["--policy", "missing.npz", "--batteries", "80,70,90", "--start-cell", "1,1"], ["not found"]),
])
def test_bad_arguments_exit_2(capsys, args, words):
    rc = main(["simulate", "--mission", str(SCEN1_PATH), *args])
    cap = capsys.readouterr()
    assert rc == 2 and cap.out == "" and "Traceback" not in cap.err
    for w in words:
        assert w in cap.err, cap.err


def test_api_raises_user_error():
    with pytest.raises(UserError):
        simulate_episode(SCEN1, "random", [80.0], (0, 0))
    with pytest.raises(UserError):
        simulate_episode(SCEN1, np.zeros((5, 9)), BAT, (0, 0))
