"""The shipped policies load against their missions (every check of the policy file) and beat random."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.core.mission import load_mission
from companion.core.policy_file import load_policy
from sim.evaluate.charger import compare, sample_conditions

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = [(f"policies/{sub}scenario-{k}.npz", k) for sub in ("", "paper-protocol/") for k in (1, 2, 3)]


@pytest.mark.parametrize(("path", "k"), SHIPPED)
def test_shipped_policy_loads_and_beats_random(path, k):
    mission = load_mission(ROOT / "mission_configs" / f"scenario-{k}.yaml")
    pol = load_policy(ROOT / path, mission)
    expected = "paper" if "paper-protocol" in path else None
    if expected:
        assert pol.meta["training"]["protocol"] == expected
    assert pol.meta["training"]["seed"] == 0
    cond = sample_conditions(mission, 2000, 17)
    out = compare(mission, {"q": pol.q, "random": "random"}, cond)
    (pair,) = out["paired"]
    assert pair["mean_diff_min"] > 3 * pair["se_min"], pair


@pytest.mark.parametrize("k", [1, 2, 3])
def test_shipped_default_policy_beats_static_too(k):
    mission = load_mission(ROOT / "mission_configs" / f"scenario-{k}.yaml")
    pol = load_policy(ROOT / f"policies/scenario-{k}.npz", mission)
    from sim.learn.qlearning import DEPLOYMENT_PROTOCOL

    assert pol.meta["training"]["protocol"] == DEPLOYMENT_PROTOCOL
    cond = sample_conditions(mission, 2000, 18)
    out = compare(mission, {"q": pol.q, "static": "static"}, cond)
    (pair,) = out["paired"]
    assert pair["mean_diff_min"] > 3 * pair["se_min"], pair


@pytest.mark.parametrize(("path", "k"), SHIPPED)
def test_retraining_gives_the_shipped_table_bit_for_bit(path, k):
    """The engine (its one-charger fast path) still trains exactly the shipped policies."""
    from sim.learn.qlearning import train

    mission = load_mission(ROOT / "mission_configs" / f"scenario-{k}.yaml")
    pol = load_policy(ROOT / path, mission)
    meta = pol.meta["training"]
    again = train(mission, meta["protocol"], seed=meta["seed"], episodes=meta["episodes"])
    assert again.steps == meta["steps"]
    np.testing.assert_array_equal(again.q, pol.q)
