"""Fleet policies: joint tables and network policies in the pickle-free policy file, refused when
corrupt or mismatched; the companion's numpy forward pass against the engine's compiled twin; the
learners seeded and reproducible; the fleet command lines."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.core import grid
from companion.core.errors import UserError
from companion.core.mission import load_mission
from companion.core.network_policy import (
    FORMAT_NAME,
    NetworkPolicy,
    architecture_of,
    input_size,
    load_network_policy,
    most_battery_first_moves,
    observation,
    save_network_policy,
    weights_sha256,
)
from companion.core.policy_file import load_policy, save_policy
from sim.cli import main
from sim.engine import kernels as fe
from sim.evaluate.fleet import evaluate_fleet, sample_fleet_conditions
from sim.learn import dqn
from sim.learn import joint_tabular as tabular
from sim.learn import qlearning as train
from sim.learn.mlp import backprop, forward_all, init_weights
from sim.model import fleet_reference as ref
from sim.model.fleet_episode import record_episode
from sim.model.reference import model_arrays

# One worker runs every fleet test: the fleet kernels then compile once per test run, not once per
# worker (numba's compile dominates these tests' time in a fresh clone).
pytestmark = pytest.mark.xdist_group("fleet-kernels")

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "mission_configs"
FLEET = load_mission(CONFIGS / "fleet-2x6.yaml")
PAIR = load_mission(CONFIGS / "pair-3x3-dropout.yaml")
MOBILE = load_mission(CONFIGS / "mobile-5x5.yaml")
SCEN1 = load_mission(CONFIGS / "scenario-1.yaml")


def _net(mission, seed=0, hidden=(16, 16), obs="fleet-v1", prior_bonus=0.0, scale=1.0) -> NetworkPolicy:
    k, n = mission.n_chargers, mission.n_ruavs
    w = init_weights([input_size(k, n, obs, prior_bonus > 0.0), *hidden, 9 * k], np.random.default_rng(seed))
    w = [x + np.random.default_rng(seed + 1).normal(scale=0.1, size=x.shape) for x in w]  # nonzero biases too
    w[-2] *= scale
    w[-1] *= scale
    return NetworkPolicy(tuple(w), k, {"architecture": architecture_of(w, k, obs, prior_bonus)})


# ---------------------------------------------------------------- tables


def test_one_charger_joint_table_is_sim_train_bit_for_bit():
    a = train.train(SCEN1, "decay", seed=4, episodes=600)
    b = tabular.train_table(SCEN1, "decay", seed=4, episodes=600)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.episode_flying_time_min, b.episode_flying_time_min)


def test_joint_table_round_trips_and_is_refused_elsewhere(tmp_path):
    r = tabular.train_table(PAIR, "decay", seed=0, episodes=300)
    assert r.q.shape == (81 * 125, 81) == PAIR.table_shape
    again = tabular.train_table(PAIR, "decay", seed=0, episodes=300, chunk_episodes=70)
    np.testing.assert_array_equal(r.q, again.q)  # seeded; chunks change nothing
    path = save_policy(tmp_path / "pair.npz", r.q, PAIR, {"learner": "joint-table"})
    assert np.array_equal(load_policy(path, PAIR).q, r.q)
    with pytest.raises(UserError, match="another mission"):
        load_policy(path, SCEN1)
    res = evaluate_fleet(PAIR, r.q, sample_fleet_conditions(PAIR, 50, 0))
    assert res.flying_time_min.shape == (50, 3)


def test_table_limit_is_a_clear_error():
    with pytest.raises(UserError, match=r"2\.59 GB.*network learner"):
        tabular.train_table(FLEET, episodes=1)


# ---------------------------------------------------------------- network policies


NETS = {"fleet-v1": {}, "fleet-v2": {"obs": "fleet-v2"},
        # small network values beside a prior: the joint move is sometimes the prior's, sometimes not
        "fleet-v2+prior": {"obs": "fleet-v2", "prior_bonus": 0.3, "scale": 0.3}}


@pytest.mark.parametrize("variant", list(NETS))
@pytest.mark.parametrize("mission", [FLEET, PAIR, MOBILE], ids=lambda m: m.name)
def test_companion_forward_pass_is_the_engines_twin(mission, variant):
    """The engine flies the network; the companion's numpy pass, fed the same observations, picks the
    same joint move at every step, and its values match the float64 forward pass."""
    net = _net(mission, **NETS[variant])
    fa = model_arrays(mission)
    cond = sample_fleet_conditions(mission, 3, 5)
    followed = deviated = 0
    for e in range(cond.n_episodes):
        rec = record_episode(fa, fe.KIND_NETWORK, np.zeros((1, 1)), cond.battery_wh[e], cond.start_cells[e],
                             int(cond.keys[e]), np.random.default_rng(0), net=fe.net_flat(net.weights, net.prior_bonus))
        s = ref.initial_state(fa, cond.battery_wh[e], cond.start_cells[e], int(cond.keys[e]))
        for t, ja in enumerate(rec["joint_action"]):
            drop = ref.dropped(fa, s)
            obs = observation(fa.rows, fa.cols, fa.capacity_wh, s.charger_cells, ~drop, s.ruav_cells, s.battery_wh,
                              s.live, ref.next_ruav_cells(fa, s))
            np.testing.assert_array_equal(obs, ref.observation(fa, s))
            acts = net.choose(obs, s.charger_cells, drop, fa.next_cell, fa.rows, fa.cols, fa.n_ruavs)
            assert ref.joint_action(acts) == ja, f"step {t}"
            prior = most_battery_first_moves(fa.rows, fa.cols, fa.next_cell, fa.n_chargers, fa.n_ruavs, obs[None])[0]
            followed += ref.joint_action(prior) == ja
            deviated += ref.joint_action(prior) != ja
            ref.step(fa, s, int(ja))
        assert s.done
    if net.prior_bonus > 0.0:  # the case is one that tests both branches
        assert followed > 0 and deviated > 0, (followed, deviated)


def test_network_file_round_trip(tmp_path):
    net = _net(FLEET)
    path = save_network_policy(tmp_path / "n.npz", net, FLEET, {"learner": "test"})
    got = load_network_policy(path, FLEET)
    for a, b in zip(got.weights, net.weights, strict=True):
        np.testing.assert_array_equal(a, b)
    assert got.meta["architecture"]["layers"] == [30, 16, 16, 18] and got.n_chargers == 2


def _forge(path: Path, arrays: dict, meta) -> Path:
    with open(path, "wb") as f:
        np.savez(f, meta=np.array(json.dumps(meta) if isinstance(meta, dict) else meta), **arrays)
    return path


def _parts(mission):
    net = _net(mission)
    arrays = {}
    for li in range(len(net.weights) // 2):
        arrays[f"w{li}"], arrays[f"b{li}"] = net.weights[2 * li], net.weights[2 * li + 1]
    meta = {"format": FORMAT_NAME, "version": 1, "mission": mission.name, "fingerprint": mission.fingerprint(),
            "architecture": {"kind": "mlp", "layers": [30, 16, 16, 18], "activation": "relu", "heads": 2,
                             "head_size": 9, "observation": "fleet-v1"},
            "weights_sha256": weights_sha256(net.weights), "training": {}}
    return arrays, meta


def _refused(path, match, mission=FLEET):
    with pytest.raises(UserError, match=match) as e:
        load_network_policy(path, mission)
    assert str(path) in str(e.value)


def test_network_refusals(tmp_path):
    arrays, meta = _parts(FLEET)
    _refused(_forge(tmp_path / "ok.npz", arrays, meta), "another mission", mission=PAIR)
    bad = dict(arrays, w1=arrays["w1"].copy())
    bad["w1"][0, 0] += 1.0
    _refused(_forge(tmp_path / "sha.npz", bad, meta), "checksum")
    nan = dict(arrays, b0=arrays["b0"].copy())
    nan["b0"][0] = np.nan
    _refused(_forge(tmp_path / "nan.npz", nan, meta), "NaN")
    _refused(_forge(tmp_path / "shape.npz", dict(arrays, w0=arrays["w0"][:, :8]), meta), r"w0.*shape \(30, 16\)")
    _refused(_forge(tmp_path / "f32.npz", dict(arrays, w2=arrays["w2"].astype(np.float32)), meta), "float64")
    missing = {k: v for k, v in arrays.items() if k != "b2"}
    _refused(_forge(tmp_path / "missing.npz", missing, meta), "'b2' is missing")
    _refused(_forge(tmp_path / "extra.npz", dict(arrays, w9=np.zeros(2)), meta), "unexpected arrays")
    _refused(_forge(tmp_path / "arch.npz", arrays, dict(meta, architecture=dict(meta["architecture"],
                                                                                activation="tanh"))), "not one")
    _refused(_forge(tmp_path / "ver.npz", arrays, dict(meta, version=7)), "version 7")
    _refused(_forge(tmp_path / "json.npz", arrays, "{not json"), "not valid JSON")
    _refused(_forge(tmp_path / "obj.npz", dict(arrays, w0=np.array([object()], dtype=object)), meta), "pickled")
    good = _forge(tmp_path / "good.npz", arrays, meta)
    (tmp_path / "trunc.npz").write_bytes(good.read_bytes()[:300])
    _refused(tmp_path / "trunc.npz", "corrupt or truncated")
    other_layers = dict(meta, fingerprint=MOBILE.fingerprint())
    _refused(_forge(tmp_path / "fp.npz", arrays, other_layers), "another mission")


def test_cli_refuses_bad_network_policy_exit_2(tmp_path):
    arrays, meta = _parts(FLEET)
    arrays["w0"] = arrays["w0"].copy()
    arrays["w0"][1, 1] = 5.0
    path = _forge(tmp_path / "altered.npz", arrays, meta)
    r = subprocess.run([sys.executable, "-m", "sim.cli", "evaluate", "--mission", str(CONFIGS / "fleet-2x6.yaml"),
                        "--policy", str(path), "random", "--episodes", "10"],
                       check=False, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "checksum" in r.stderr and r.stdout == ""


# ---------------------------------------------------------------- the DQN learner


def test_dqn_is_seeded_and_reproducible(tmp_path):
    cfg = dataclasses.replace(dqn.DEFAULTS, hidden=(16, 16))
    a, b, c = (dqn.train_dqn(PAIR, seed=s, episodes=24, config=cfg) for s in (3, 3, 4))
    assert a.updates > 0 and a.env_steps > 1000
    for x, y in zip(a.network.weights, b.network.weights, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not all(np.array_equal(x, y) for x, y in zip(a.network.weights, c.network.weights, strict=True))
    np.testing.assert_array_equal(a.curve_greedy_min, b.curve_greedy_min)
    # the same seed writes the same policy file, byte for byte (no wall time, no zip time stamps)
    fa, fb = (save_network_policy(tmp_path / f"{n}.npz", r.network, PAIR, r.metadata) for n, r in (("a", a), ("b", b)))
    assert Path(fa).read_bytes() == Path(fb).read_bytes()


def test_dqn_gradient_matches_finite_differences():
    rng = np.random.default_rng(0)
    w = init_weights([5, 4, 3], rng)
    x = rng.normal(size=(7, 5))
    d_out = rng.normal(size=(7, 3))
    grads = backprop(w, forward_all(w, x), d_out)
    for wi in (0, 1, 2, 3):
        for idx in [(0,), (1,)] if w[wi].ndim == 1 else [(0, 0), (2, 1)]:
            w2 = [v.copy() for v in w]
            w2[wi][idx] += 1e-6
            w3 = [v.copy() for v in w]
            w3[wi][idx] -= 1e-6
            num = ((forward_all(w2, x)[-1] * d_out).sum() - (forward_all(w3, x)[-1] * d_out).sum()) / 2e-6
            assert grads[wi][idx] == pytest.approx(num, rel=1e-5, abs=1e-8)


# ---------------------------------------------------------------- command lines


def test_cli_fleet_train_evaluate_simulate(tmp_path, capsys):
    pol = tmp_path / "pair.npz"
    assert main(["train", "--mission", str(CONFIGS / "pair-3x3-dropout.yaml"), "--protocol", "decay", "--episodes",
                 "200", "--out", str(pol), "--no-progress"]) == 0
    assert "joint table" in capsys.readouterr().out
    assert main(["evaluate", "--mission", str(CONFIGS / "pair-3x3-dropout.yaml"), "--policy", str(pol), "random",
                 "tour", "--episodes", "50", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["policies"]) == {"pair", "random", "tour"} and out["n_episodes"] == 50
    assert {"mean_min", "min_min", "jain", "harvested_wh"} <= set(out["paired"][0])
    dest = tmp_path / "ep.json"
    assert main(["simulate", "--mission", str(CONFIGS / "pair-3x3-dropout.yaml"), "--policy", str(pol),
                 "--batteries", "80,70,90", "--start-cell", "0,0", "--start-cell", "2,2", "--out", str(dest)]) == 0
    text = capsys.readouterr().out
    assert "charger 0 path:" in text and "charger 1 path:" in text
    ep = json.loads(dest.read_text())
    assert len(ep["charger_paths"]) == 2 and ep["charger_paths"][0][0] != ep["charger_paths"][1][0]
    assert ep["start_cells"] == [[0, 0], [2, 2]]


@pytest.mark.parametrize("args, words", [
    (["--start-cell", "0,0"], "give --start-cell R,C 2 times"),
    (["--start-cell", "0,0", "--start-cell", "0,0"], "distinct"),
    (["--start-cell", "0,0", "--start-cell", "9,9"], "outside"),
])
def test_cli_fleet_simulate_bad_start_cells_exit_2(capsys, args, words):
    rc = main(["simulate", "--mission", str(CONFIGS / "fleet-2x6.yaml"), "--policy", "random",
               "--batteries", "80,70,90,60,65,99", *args])
    err = capsys.readouterr().err
    assert rc == 2 and words in err


def test_cli_one_charger_refuses_two_start_cells(capsys):
    rc = main(["simulate", "--mission", str(CONFIGS / "scenario-1.yaml"), "--policy", "random",
               "--batteries", "80,70,90", "--start-cell", "1,1", "--start-cell", "0,0"])
    assert rc == 2 and "one charger" in capsys.readouterr().err


def test_grid_action_names_cover_joint_moves():
    assert ref.split_action(ref.joint_action([grid.HOVER, 8]), 2) == [4, 8]
