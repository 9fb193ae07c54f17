"""The paired evaluator and ``tuav evaluate`` / ``tuav train`` on the command line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from engine_missions import MISSIONS

from companion.core.errors import UserError
from companion.core.policy_file import load_policy
from sim.cli import main
from sim.evaluate.charger import POLICY_NAMES, Conditions, EvalResult, compare, evaluate, sample_conditions

ROOT = Path(__file__).resolve().parents[1]
SC1 = str(ROOT / "mission_configs" / "scenario-1.yaml")


def test_compare_statistics_are_paired():
    mission = MISSIONS["scenario-1"]()
    cond = sample_conditions(mission, 400, 0)
    res = {name: evaluate(mission, name, cond) for name in POLICY_NAMES}
    out = compare(mission, dict(zip(POLICY_NAMES, POLICY_NAMES, strict=True)), cond, results=res)
    json.dumps(out)  # plain data
    assert out["n_episodes"] == 400 and len(out["paired"]) == 6
    pair = next(p for p in out["paired"] if (p["a"], p["b"]) == ("oracle", "no-charge"))
    d = res["oracle"].episode_mean_min - res["no-charge"].episode_mean_min
    assert pair["mean_diff_min"] == pytest.approx(d.mean())
    assert pair["se_min"] == pytest.approx(d.std(ddof=1) / np.sqrt(d.size))
    assert pair["verdict"] == "oracle better"
    # Pairing: the difference's error is far below either policy's own error.
    assert pair["se_min"] < 0.2 * out["policies"]["oracle"]["se_min"]
    same = compare(mission, {"a": "static", "b": "static"}, cond)["paired"][0]
    assert same["verdict"] == "no significant difference" and same["mean_diff_min"] == 0.0


def test_episode_mean_and_static_ignores_start_cell():
    mission = MISSIONS["scenario-1"]()
    b = np.array([[80.0, 70.0, 90.0]] * 3)
    r = evaluate(mission, "static", Conditions(b, np.array([0, 4, 8])))
    assert isinstance(r, EvalResult) and r.episode_mean_min.shape == (3,)
    np.testing.assert_array_equal(r.flying_time_min[0], r.flying_time_min[2])
    assert r.episode_mean_min[0] == pytest.approx(r.flying_time_min[0].mean())


def test_evaluate_errors():
    mission = MISSIONS["scenario-1"]()
    cond = sample_conditions(mission, 5, 0)
    with pytest.raises(UserError, match="unknown policy"):
        evaluate(mission, "greedy", cond)
    with pytest.raises(UserError, match="shape"):
        evaluate(mission, np.zeros((10, 9)), cond)
    with pytest.raises(ValueError):
        evaluate(mission, "random", Conditions(np.zeros((5, 2)), np.zeros(5, dtype=np.int64)))
    with pytest.raises(UserError):
        sample_conditions(mission, 0, 0)


def test_cli_train_then_evaluate(tmp_path, capsys):
    out = tmp_path / "p.npz"
    assert main(["train", "--mission", SC1, "--episodes", "300", "--seed", "4", "--protocol", "decay",
                 "--no-progress", "--out", str(out)]) == 0
    line = capsys.readouterr().out.strip()
    assert "300 episodes" in line and str(out) in line
    pol = load_policy(out, MISSIONS["scenario-1"]())
    assert pol.meta["training"]["protocol"] == "decay" and pol.meta["training"]["seed"] == 4
    assert main(["evaluate", "--mission", SC1, "--policy", str(out), "random", "no-charge",
                 "--episodes", "200", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data["policies"]) == {"p", "random", "no-charge"} and data["n_episodes"] == 200
    assert main(["evaluate", "--mission", SC1, "--policy", "static", "oracle", "--episodes", "50"]) == 0
    text = capsys.readouterr().out
    assert "oracle better" in text and "paired differences" in text


def test_cli_progress_bar_on_stderr(tmp_path, capsys):
    assert main(["train", "--mission", SC1, "--episodes", "200", "--out", str(tmp_path / "q.npz")]) == 0
    cap = capsys.readouterr()
    assert "flying" in cap.err and "min" in cap.err
    assert "trained scenario-1" in cap.out


@pytest.mark.parametrize("argv, needle", [
    (["train", "--mission", SC1, "--episodes", "0", "--out", "X"], "--episodes"),
    (["evaluate", "--mission", SC1, "--policy", "nonsense"], "neither a policy file"),
    (["evaluate", "--mission", SC1, "--policy", "missing.npz"], "not found"),
    (["evaluate", "--mission", SC1, "--policy", "random", "--episodes", "0"], "--episodes"),
])
def test_cli_user_errors_exit_2(argv, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_cli_refuses_policy_of_other_mission(capsys):
    sc2 = str(ROOT / "mission_configs" / "scenario-2.yaml")
    assert main(["evaluate", "--mission", sc2, "--policy", str(ROOT / "policies" / "scenario-1.npz")]) == 2
    assert "another mission" in capsys.readouterr().err
