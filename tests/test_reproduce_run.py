"""tuav reproduce on a tiny setting: every file appears, the same seed gives the same table and figures."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sim.cli import main
from sim.experiments import reproduce

FILES = ("config.json", "summary.json", "learning_curves.npz", "fig3_training.png", "fig4_policies.png",
         "fig5_power.png", "results_table.md", "results_table.csv", "timing.json")
TINY = {"n_seeds": 2, "seed": 7, "episodes": 300, "eval_episodes": 200, "progress": False}


def test_reproduce_tiny_end_to_end(tmp_path, capsys):
    # One test (not a module fixture) so that pytest-xdist runs the two tiny runs once, not per worker.
    out_a = tmp_path / "a"
    res = reproduce.run_reproduction(out_a, workers=2, **TINY)
    _check_files(out_a)
    _check_summary(res["summary"])

    # The same config again, through the CLI, in one process: byte-identical tables and figures.
    out_b = tmp_path / "b"
    rc = main(["reproduce", "--config", str(out_a / "config.json"), "--out", str(out_b), "--workers", "1", "--quiet"])
    assert rc == 0
    for name in ("results_table.md", "results_table.csv", "summary.json", "config.json", "learning_curves.npz",
                 "fig3_training.png", "fig4_policies.png", "fig5_power.png"):
        assert (out_a / name).read_bytes() == (out_b / name).read_bytes(), name

    # Figures and tables redraw from the run's data alone.
    (out_b / "results_table.md").unlink()
    (out_b / "fig4_policies.png").unlink()
    assert main(["reproduce", "--replot", "--out", str(out_b)]) == 0
    assert (out_a / "results_table.md").read_bytes() == (out_b / "results_table.md").read_bytes()
    assert (out_a / "fig4_policies.png").read_bytes() == (out_b / "fig4_policies.png").read_bytes()
    capsys.readouterr()

    # Points train with the parameters the config records (a rerun of an old config is faithful).
    cfg = json.loads((out_a / "config.json").read_text())
    cfg["settings"][0]["protocols"]["paper"]["alpha"] = 0.123
    pts = [p for p in reproduce.sweep_points(cfg) if p.labels.get("learner") == "paper"
           and p.labels["setting"] == cfg["settings"][0]["key"]]
    assert len(pts) == 2 and {p.config["learner"]["alpha"] for p in pts} == {0.123}

    # Another seed gives other evaluation conditions, hence another table.
    other = reproduce.build_config(2, 8, 300, 200)
    assert other["training_seeds"] == [8, 9]
    assert _conditions_of(other) != _conditions_of(json.loads((out_a / "config.json").read_text()))


def _conditions_of(config) -> list[float]:
    from companion.core.mission import mission_from_dict
    from sim.evaluate.charger import sample_conditions

    st = config["settings"][0]
    m = mission_from_dict(st["mission"], "x")
    return sample_conditions(m, 5, config["seed"]).battery_wh.ravel().tolist()


def _check_files(out):
    for name in FILES:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert (out / "fig3_training.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (out / "results_table.md").read_text()
    assert "paper" in md and "71.5 → 77.0" in md and "14 %" in md and "19 %" in md
    csv_lines = (out / "results_table.csv").read_text().splitlines()
    # 7 settings x (2 protocols + 4 baselines) rows + header
    assert len(csv_lines) == 1 + 7 * 6
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["training_seeds"] == [7, 8] and cfg["eval_episodes"] == 200
    assert len(cfg["settings"]) == 7 and cfg["settings"][0]["mission"]["radio"]["pt_w"] == 35.0
    assert {s["pt_w"] for s in cfg["settings"] if "fig5" in s["figures"]} == {15.0, 25.0, 35.0, 45.0, 55.0}
    assert "numpy" in cfg["versions"] and cfg["protocols"]
    assert all(cfg["settings"][0]["protocols"][p]["episodes"] == 300 for p in cfg["protocols"])


def _check_summary(summary):
    for st in summary["settings"]:
        pols = st["policies"]
        assert pols["oracle"]["oracle_gain_pct"] == pytest.approx(100.0)
        assert pols["no-charge"]["oracle_gain_pct"] == pytest.approx(0.0)
        # no charging: (B - 20) / 50 h with B ~ U(60, 100): mean 72 min up to sampling noise
        assert abs(pols["no-charge"]["mean_min"] - 72.0) < 5 * pols["no-charge"]["se_min"] + 0.5
        # a paired difference is the difference of the means (same episodes)
        d = pols["oracle"]["vs"]["random"]["diff_min"]
        assert d == pytest.approx(pols["oracle"]["mean_min"] - pols["random"]["mean_min"], abs=1e-9)
        for p in summary["protocols"]:
            assert len(st["policies"][f"q-{p}"]["per_seed_mean_min"]) == 2


def test_cli_errors(tmp_path, capsys):
    assert main(["reproduce", "--seeds", "0", "--out", str(tmp_path)]) == 2
    assert main(["reproduce", "--replot", "--out", str(tmp_path / "empty")]) == 2
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    assert main(["reproduce", "--config", str(bad), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--seeds" in err and "summary.json" in err and "not a tuav reproduce config" in err
    assert "Traceback" not in err


def test_two_way_se_by_hand():
    # y = [[1, 2], [3, 4]]: seed means 1.5, 3.5 -> var 2, / K=2 -> 1;
    # episode means 2, 3 -> var 0.5, / E=2 -> 0.25; SE = sqrt(1.25)
    mean, se = reproduce.two_way_se(np.array([[1.0, 2.0], [3.0, 4.0]]))
    assert mean == 2.5 and se == pytest.approx(math.sqrt(1.25))
    # one seed: only the episode term: values 1, 2, 3 -> var 1, / 3 -> SE = sqrt(1/3)
    assert reproduce.two_way_se(np.array([[1.0, 2.0, 3.0]]))[1] == pytest.approx(math.sqrt(1 / 3))
    # paired: learned [[2, 4], [4, 6]] minus base [1, 2] -> d = [[1, 2], [3, 4]]
    p = reproduce.paired(np.array([[2.0, 4.0], [4.0, 6.0]]), np.array([1.0, 2.0]))
    assert p["diff_min"] == 2.5 and p["se_min"] == pytest.approx(math.sqrt(1.25))
    assert p["gain_pct"] == pytest.approx(100 * 2.5 / 1.5)
    assert p["z"] == pytest.approx(2.5 / math.sqrt(1.25)) and not p["better_3se"]
    # per seed: seed 0 d = [1, 2]: mean 1.5, SE 0.5 -> exactly 3 SE, not beyond;
    # seed 1 d = [3, 4]: mean 3.5 > 3 * 0.5 -> beyond
    assert p["seeds_better_3se"] == 1
