"""The occupancy bound (sim.evaluate.occupancy): recorded episodes are the evaluator's bit for bit, no
policy exceeds the bound, most-battery-first comes within a few per cent of it on the static fleets,
and ``tuav evaluate --json`` reports every policy's share."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from companion.core.mission import load_mission
from companion.core.network_policy import load_network_policy
from sim.cli import main
from sim.evaluate.baselines import FLEET_POLICY_NAMES
from sim.evaluate.fleet import evaluate_fleet, sample_fleet_conditions
from sim.evaluate.occupancy import no_charge_bound, occupancy
from sim.model.reference import model_arrays

pytestmark = pytest.mark.xdist_group("fleet-kernels")

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "mission_configs"
MISSIONS = ["fleet-2x6", "city-10x10", "mobile-5x5", "pair-3x3-dropout", "scenario-1"]


def _policies(mission):
    """Every baseline, a random joint table where one fits and the shipped network where there is one."""
    out = dict.fromkeys(FLEET_POLICY_NAMES)
    out = {name: name for name in out}
    fa = model_arrays(mission)
    if fa.n_table_states * fa.n_joint_actions <= 1 << 22:
        out["table"] = np.random.default_rng(1).random((fa.n_table_states, fa.n_joint_actions))
    shipped = ROOT / "policies" / "fleet" / f"{mission.name}-residual-seed0.npz"
    if shipped.exists():
        out["network"] = load_network_policy(shipped, mission)
    return out


@pytest.mark.parametrize("name", MISSIONS)
def test_recorded_episodes_are_the_evaluators_and_never_beat_the_bound(name):
    mission = load_mission(CONFIGS / f"{name}.yaml")
    cond = sample_fleet_conditions(mission, 150, 3)
    for label, policy in _policies(mission).items():
        plain = evaluate_fleet(mission, policy, cond, seed=4)
        rec = evaluate_fleet(mission, policy, cond, seed=4, occupancy=True)
        np.testing.assert_array_equal(rec.flying_time_min, plain.flying_time_min, err_msg=label)
        np.testing.assert_array_equal(rec.harvested_wh, plain.harvested_wh, err_msg=label)
        assert np.all(rec.occupied <= rec.bound) and np.all(rec.bound > 0), label
        assert 0.0 <= rec.occupancy_share <= 1.0 and plain.occupancy_share is None
        if label == "no-charge":
            assert rec.occupancy_share == 0.0


@pytest.mark.parametrize("name", ["fleet-2x6", "city-10x10", "pair-3x3-dropout"])
def test_most_battery_first_is_near_the_bound_on_static_fleets(name):
    """With static rUAVs most-battery-first hovers over a distinct live rUAV almost every step; the
    other claim rule and the fixed cells stay further from the bound."""
    mission = load_mission(CONFIGS / f"{name}.yaml")
    cond = sample_fleet_conditions(mission, 300, 0)
    share = {p: evaluate_fleet(mission, p, cond, occupancy=True).occupancy_share
             for p in ("most-battery-first", "lowest-battery-first", "static", "random")}
    assert share["most-battery-first"] >= 0.97, share
    assert share["most-battery-first"] > max(share["lowest-battery-first"], share["static"], share["random"])


def test_occupancy_counts_by_hand():
    """Two chargers, three rUAVs over three steps: charger 1 drops out before step 2, rUAV 2 has left by
    step 1; two rUAVs on one cell count once."""
    k, n = 2, 3
    obs = np.zeros((3, 3 * k + 4 * n))
    obs[:, 2] = 1.0  # charger 0 live throughout
    obs[:2, 5] = 1.0  # charger 1 live in steps 0 and 1
    for i, live_steps in enumerate(([0, 1, 2], [0, 1, 2], [0])):
        obs[live_steps, 3 * k + 4 * i + 1] = 1.0
    chargers = np.array([[0, 1], [5, 2], [2, 3]])
    ruavs = np.array([[0, 0, 1], [5, 5, 2], [2, 9, 3]])  # step 1: rUAVs 0 and 1 both under charger 0
    # step 0: both chargers over live rUAVs (2 of min(2, 3) = 2); step 1: charger 0 over two rUAVs on one
    # cell, charger 1 over gone rUAV 2 (1 of 2); step 2: charger 0 over rUAV 0, charger 1 dropped (1 of 1)
    assert occupancy(obs, chargers, ruavs, k, n) == (4, 5)


def test_no_charge_bound_counts_the_flying_steps():
    mission = load_mission(CONFIGS / "pair-3x3-dropout.yaml")  # charger 1 drops out from step 90
    fa = model_arrays(mission)
    battery = np.array([[60.0, 80.0, 100.0]])
    steps = [int(np.floor((b - 20.0) / 50.0 * 3600.0 / 20.0)) + 1 for b in battery[0]]  # 145, 217, 289
    want = sum(min(2 if t < 90 else 1, sum(t < s for s in steps)) for t in range(max(steps)))
    assert no_charge_bound(fa, battery, 2)[0] == want


@pytest.mark.parametrize("name", ["pair-3x3-dropout", "scenario-1"])
def test_cli_evaluate_json_gives_each_policys_occupancy_share(name, capsys):
    one = name == "scenario-1"
    pols = ["random", "static", "oracle" if one else "most-battery-first", "no-charge"]
    assert main(["evaluate", "--mission", str(CONFIGS / f"{name}.yaml"), "--policy", *pols, "--episodes", "100",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    shares = {p: v["occupancy_share"] for p, v in out["policies"].items()}
    assert set(shares) == set(pols) and shares["no-charge"] == 0.0
    assert all(0.0 <= s <= 1.0 for s in shares.values())
    assert shares[pols[2]] == max(shares.values()) > 0.9
    assert main(["evaluate", "--mission", str(CONFIGS / f"{name}.yaml"), "--policy", *pols, "--episodes", "100"]) == 0
    assert "occupancy" in capsys.readouterr().out
