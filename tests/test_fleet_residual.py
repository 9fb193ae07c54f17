"""The fleet-v2 observation, network policies with a most-battery-first prior and the residual learner."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from fleet_observation import observed_cells

from companion.core.errors import UserError
from companion.core.mission import load_mission
from companion.core.network_policy import (
    NetworkPolicy,
    architecture_of,
    input_size,
    load_network_policy,
    observation_size,
    save_network_policy,
)
from sim.engine import kernels as fe
from sim.evaluate.fleet import evaluate_fleet, sample_fleet_conditions
from sim.learn import residual
from sim.learn.deep_q import EpisodeBatches, greedy_mean_flying_min, training_episodes
from sim.learn.mlp import init_weights
from sim.learn.qlearning import STREAM_TRAIN
from sim.model import fleet_reference as ref
from sim.model.reference import model_arrays

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "mission_configs"
FLEET = load_mission(CONFIGS / "fleet-2x6.yaml")
PAIR = load_mission(CONFIGS / "pair-3x3-dropout.yaml")
MOBILE = load_mission(CONFIGS / "mobile-5x5.yaml")


def _zero_residual(mission, bonus=0.5, hidden=(8,)) -> NetworkPolicy:
    k, n = mission.n_chargers, mission.n_ruavs
    w = init_weights([input_size(k, n, "fleet-v2", True), *hidden, 9 * k], np.random.default_rng(0))
    w[-2][:] = 0.0
    w[-1][:] = 0.0
    return NetworkPolicy(tuple(w), k, {"architecture": architecture_of(w, k, "fleet-v2", bonus)})


def test_fleet_v2_shows_where_path_ruavs_will_be():
    """The last 2n entries: a path rUAV's cell during the coming step (what the step then puts it on),
    every other rUAV's current cell; the first 3K + 4n are fleet-v1 unchanged."""
    fa = model_arrays(MOBILE)
    k, n = fa.n_chargers, fa.n_ruavs
    s = ref.initial_state(fa, [90.0, 80.0, 70.0, 60.0], [12], key=7)
    moved_ahead = 0
    for _ in range(40):
        obs = ref.observation(fa, s)
        assert obs.shape == (observation_size(k, n),) == (3 * k + 6 * n,)
        told = observed_cells(fa.rows, fa.cols, obs[None], 3 * k + 4 * n, n, 2)[0]
        now = s.ruav_cells.copy()
        ref.step(fa, s, 4)  # hover
        for i in (0, 1):  # the path rUAVs
            assert told[i] == s.ruav_cells[i]
            moved_ahead += told[i] != now[i]
        assert told[3] == now[3] == s.ruav_cells[3]  # static
        assert told[2] == now[2]  # a random walk is not foretold
    assert moved_ahead >= 10  # the paths moved, and the observation said so a step ahead


@pytest.mark.parametrize("mission", [FLEET, PAIR, MOBILE], ids=lambda m: m.name)
def test_a_zero_network_with_the_prior_is_most_battery_first(mission):
    """The residual learner's starting point: every episode's flying times are most-battery-first's."""
    cond = sample_fleet_conditions(mission, 200, 3)
    net = _zero_residual(mission)
    got = evaluate_fleet(mission, net, cond)
    want = evaluate_fleet(mission, "most-battery-first", cond)
    np.testing.assert_array_equal(got.flying_time_min, want.flying_time_min)
    np.testing.assert_array_equal(got.harvested_wh, want.harvested_wh)


def test_prior_policy_file_round_trip_and_refusals(tmp_path):
    net = _zero_residual(FLEET, bonus=0.75)
    path = save_network_policy(tmp_path / "r.npz", net, FLEET, {"learner": "test"})
    got = load_network_policy(path, FLEET)
    assert got.prior_bonus == 0.75 and got.meta["architecture"]["observation"] == "fleet-v2"
    assert got.layer_sizes[0] == 2 * 3 + 6 * 6 + 2 * 9  # fleet-v2, then the prior's moves one-hot
    with np.load(path, allow_pickle=False) as z:
        arrays = {name: z[name] for name in z.files if name != "meta"}
        meta = json.loads(str(z["meta"]))

    def forged(name, **arch):
        m = dict(meta, architecture=dict(meta["architecture"], **arch))
        p = tmp_path / name
        with open(p, "wb") as f:
            np.savez(f, meta=np.array(json.dumps(m)), **arrays)
        return p

    for name, prior in (("neg.npz", {"policy": "most-battery-first", "bonus": -1.0}),
                        ("str.npz", {"policy": "most-battery-first", "bonus": "1"}),
                        ("who.npz", {"policy": "lowest-battery-first", "bonus": 1.0}),
                        ("extra.npz", {"policy": "most-battery-first", "bonus": 1.0, "scale": 2.0})):
        with pytest.raises(UserError, match=r"architecture\.prior") as e:
            load_network_policy(forged(name, prior=prior), FLEET)
        assert name in str(e.value)
    with pytest.raises(UserError, match="observation one of fleet-v1, fleet-v2"):
        load_network_policy(forged("v9.npz", observation="fleet-v9"), FLEET)
    with pytest.raises(UserError, match="takes 60 inputs"):  # a fleet-v2 network labelled fleet-v1
        load_network_policy(forged("v1.npz", observation="fleet-v1"), FLEET)


def test_harvest_reward_is_read_back_exactly():
    """The learner's reward: the harvest of each step (in charger-step units) from the engine's reward."""
    fa = model_arrays(MOBILE)
    batches = EpisodeBatches(fa, MOBILE, observation_size(1, 4))
    rows = batches.collect(init_weights([observation_size(1, 4), 8, 9], np.random.default_rng(0)), 0.5, 2,
                           np.random.default_rng(1), np.random.default_rng(2))
    starts = np.flatnonzero(batches.action[:rows] >= 0)
    units = residual.step_harvest_units(fa, MOBILE, batches.obs[starts], batches.obs[starts + 1],
                                        batches.reward[starts])
    unit_wh = fa.pair_w.max() * fa.step_s / 3600.0
    first = starts[:batches.steps[0]]  # episode 0, replayed in the plain-Python model
    bat = MOBILE.battery
    assert units.min() >= 0.0 and 0.9 < units.max() < 1.1  # overhead one rUAV, ~1 % to the others
    total_wh = units[:first.size].sum() * unit_wh
    # every Wh harvested is flying time: sum of (flying time - the uncharged one) * consumption
    ft_s = batches.flying_min[0] * 60.0
    b0 = batches.obs[0, 3 + 0:3 + 16:4] * bat.capacity_wh
    uncharged_s = (b0 - bat.reserve_wh) / bat.consumption_w * 3600.0
    assert total_wh == pytest.approx(((ft_s - uncharged_s) * bat.consumption_w / 3600.0).sum(), rel=1e-9)


def test_residual_is_seeded_and_starts_at_most_battery_first(tmp_path):
    cfg = dataclasses.replace(residual.DEFAULTS, eval_episodes=40, eval_every=8, hidden=(16, 16))
    a, b, c = (residual.train_residual(MOBILE, seed=s, episodes=16, config=cfg) for s in (2, 2, 3))
    assert a.updates > 0 and a.network.prior_bonus == residual.DEFAULTS.prior_bonus
    for x, y in zip(a.network.weights, b.network.weights, strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.curve_greedy_min, b.curve_greedy_min)
    assert not np.array_equal(a.curve_greedy_min, c.curve_greedy_min) or \
        not all(np.array_equal(x, y) for x, y in zip(a.network.weights, c.network.weights, strict=True))
    # the first evaluation is most-battery-first's, on the same episodes
    cond = training_episodes(model_arrays(MOBILE), MOBILE, np.random.default_rng(
        np.random.SeedSequence(2, spawn_key=(STREAM_TRAIN,)).spawn(5)[4]), 40)
    mbf = greedy_mean_flying_min(model_arrays(MOBILE), None, *cond, kind=fe.KIND_MOST_FIRST)
    assert a.curve_greedy_min[0] == mbf
    assert a.metadata["final_greedy_mean_flying_time_min"] == a.curve_greedy_min.max() >= mbf
    fa_, fb_ = (save_network_policy(tmp_path / f"{n}.npz", r.network, MOBILE, r.metadata)
                for n, r in (("a", a), ("b", b)))
    assert Path(fa_).read_bytes() == Path(fb_).read_bytes()
    assert load_network_policy(fa_, MOBILE).prior_bonus == residual.DEFAULTS.prior_bonus
    # a later evaluation replaces the start only if clearly better: with an unreachable bar the kept
    # policy is the untrained one, most-battery-first itself
    strict = residual.train_residual(MOBILE, seed=2, episodes=16, config=dataclasses.replace(cfg, keep_se=1e9))
    np.testing.assert_array_equal(strict.curve_greedy_min, a.curve_greedy_min)
    assert strict.metadata["kept_evaluation_episode"] == 0 and strict.metadata["parameters"]["keep_se"] == 1e9
    assert strict.metadata["final_greedy_mean_flying_time_min"] == mbf
    assert not strict.network.weights[-2].any()


def test_cli_residual_train_evaluate_simulate(tmp_path, capsys):
    """``tuav train --learner residual`` writes a prior network policy that evaluate and simulate fly."""
    from sim.cli import main

    mission = str(CONFIGS / "mobile-5x5.yaml")
    pol = tmp_path / "mobile.npz"
    assert main(["train", "--mission", mission, "--learner", "residual", "--episodes", "8", "--out", str(pol),
                 "--no-progress", "--eval-episodes", "20", "--prior-bonus", "0.75"]) == 0
    assert "residual" in capsys.readouterr().out
    trained = load_network_policy(pol, MOBILE)
    assert trained.prior_bonus == 0.75 and trained.meta["training"]["parameters"]["eval_episodes"] == 20
    assert main(["evaluate", "--mission", mission, "--policy", str(pol), "most-battery-first", "--episodes", "30",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["policies"]) == {"mobile", "most-battery-first"}
    dest = tmp_path / "ep.json"
    assert main(["simulate", "--mission", mission, "--policy", str(pol), "--batteries", "80,70,90,60",
                 "--start-cell", "2,0", "--out", str(dest)]) == 0
    ep = json.loads(dest.read_text())
    assert ep["n_steps"] > 100 and len(ep["charger_paths"][0]) == ep["n_steps"]


def test_fleet_reproduce_writes_table_figures_and_policy(tmp_path, capsys, monkeypatch):
    """``tuav fleet-reproduce`` end to end on one mission, small: the JSON, the table (with where each
    residual seed kept its policy), the three figures and the first seed's policy file, which loads;
    ``--render-only`` rebuilds the same table from the JSON."""
    from sim.cli import main

    monkeypatch.setattr(residual, "DEFAULTS", dataclasses.replace(residual.DEFAULTS, eval_episodes=20, eval_every=8,
                                                                  hidden=(16, 16)))
    out, pols = tmp_path / "fleet", tmp_path / "pols"
    assert main(["fleet-reproduce", "--missions", "mobile-5x5", "--seeds", "2", "--episodes", "40",
                 "--dqn-episodes", "16", "--out", str(out), "--policies", str(pols)]) == 0
    assert json.loads(capsys.readouterr().out)["mobile-5x5"] > 70.0
    summary = json.loads((out / "fleet_mobile-5x5.json").read_text())
    assert summary["learner"] == "residual" and summary["eval_episodes"] == 40 and len(summary["curves"]) == 2
    shares = {p: v["occupancy_share"] for p, v in summary["policies"].items()}
    assert all(0.0 <= x <= 1.0 for x in shares.values()) and shares["no-charge"] == 0.0
    assert shares["most-battery-first"] > shares["static"]
    assert all(c["kept_episode"] in c["episodes"] for c in summary["curves"])
    table = (out / "fleet_table.md").read_text()
    assert "learner residual" in table and "Kept policy per seed" in table and "| occupancy share |" in table
    for name in ("fleet_policies.png", "fleet_learning_curves.png", "fleet_episode_mobile-5x5.png"):
        assert (out / name).stat().st_size > 10_000
    kept = load_network_policy(pols / "mobile-5x5-residual-seed0.npz", MOBILE)
    assert kept.prior_bonus == residual.DEFAULTS.prior_bonus
    (out / "fleet_table.md").unlink()
    assert main(["fleet-reproduce", "--render-only", "--out", str(out), "--policies", str(pols)]) == 0
    assert (out / "fleet_table.md").read_text() == table
