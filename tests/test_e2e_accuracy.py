"""End to end over MAVLink vs the offline simulation, 5 seeds x both flavours (``tuav demo --json``,
in lockstep: the same result at any machine load).

Each run flies a mission's shipped policy through the mock vehicle, the rUAV emulator and the
companion, and compares with ``simulate_episode`` from the same initial batteries and start cell:
every rUAV's flying time within 0.25 min, the total harvested energy within 10 %.

The 5 seeds x 2 flavours of scenario-1, and 4 runs of scenarios 2 and 3, use a narrower initial
battery range ([22, 28] Wh: episodes of 2-10 min instead of 50-100 min) to keep the suite's wall
time modest. Everything the policy depends on (the fingerprint: grid, rUAV cells, levels,
capacity, reserve, step) is unchanged, so the shipped policy flies it. One full-length scenario-1
run per flavour (seed 0, ~100 s each on a busy machine) checks a whole mission. All run one after the other on one
xdist worker. All 20 full-length runs over the three scenarios are in
results/e2e_accuracy.md (``python -m benchmarks.bench_e2e --accuracy``).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from demo_guard import one_demo_at_a_time, shared_lock_path

# Every demo of this module on one xdist worker, one at a time (make test runs --dist loadgroup): a
# lockstep demo is not thrown off by load, but two at once share the 2 cores with the rest of the
# suite. Each demo holds the session's demo lock (demo_guard.py), so a test fails if two of them
# ever overlap.
pytestmark = pytest.mark.xdist_group("e2e-accuracy")

ROOT = Path(__file__).resolve().parents[1]
SEEDS = range(5)


def short_mission(tmp_path: Path, name: str = "scenario-1") -> Path:
    data = yaml.safe_load((ROOT / "mission_configs" / f"{name}.yaml").read_text())
    data["battery"]["init_range_wh"] = [22.0, 28.0]
    p = tmp_path / f"{name}-short.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


@pytest.fixture
def run_demo_json(request, tmp_path_factory, tmp_path):
    """``tuav demo --json`` with the given arguments, holding the session's demo lock."""
    lock = shared_lock_path(tmp_path_factory)

    def run(*extra: str, timeout_s: float = 150.0) -> dict:
        with one_demo_at_a_time(lock, request.node.nodeid):
            return _demo_json(tmp_path, *extra, timeout_s=timeout_s)

    return run


def _demo_json(tmp_path: Path, *extra: str, timeout_s: float) -> dict:
    cmd = [sys.executable, "-m", "sim.cli", "demo", "--json", "--log-dir", str(tmp_path / "logs"), *extra]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s, check=False)
    assert r.stdout.strip(), f"no JSON on stdout; stderr:\n{r.stderr[-3000:]}"
    out = json.loads(r.stdout.strip().splitlines()[-1])
    out["_rc"] = r.returncode
    out["_stderr"] = r.stderr
    return out


def assert_matches_the_simulation(out: dict) -> None:
    e2e, sim = out["e2e"], out["sim"]
    assert set(out) >= {"e2e", "sim"}
    assert set(e2e) >= {"flying_time_min", "harvested_wh", "completed", "events"}
    assert set(sim) >= {"flying_time_min", "harvested_wh"}
    assert e2e["completed"], f"mission did not complete; events: {e2e['events']}\n{out['_stderr'][-2000:]}"
    assert out["_rc"] == 0
    assert len(e2e["flying_time_min"]) == len(sim["flying_time_min"]) == 3
    for i, (a, b) in enumerate(zip(e2e["flying_time_min"], sim["flying_time_min"])):
        assert abs(a - b) <= 0.25, f"rUAV {i}: e2e {a:.3f} min vs sim {b:.3f} min"
    assert e2e["harvested_wh"] == pytest.approx(sim["harvested_wh"], rel=0.10)
    # The companion's flying times (from LEFT_S) agree with what the emulator integrated.
    for a, b in zip(e2e["flying_time_min"], e2e["emulator_flying_time_min"]):
        assert abs(a - b) < 0.02


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
@pytest.mark.parametrize("seed", SEEDS)
def test_end_to_end_matches_the_simulation(run_demo_json, tmp_path, flavour, seed):
    mission = short_mission(tmp_path)
    out = run_demo_json("--mission", str(mission), "--flavour", flavour, "--seed", str(seed))
    assert_matches_the_simulation(out)


# Scenarios 2 and 3: their policies move between cells almost every step, so the charger's transit
# (which the model does not have) weighs most there.
@pytest.mark.parametrize(("name", "flavour", "seed"), [("scenario-2", "px4", 0), ("scenario-2", "ardupilot", 1),
                                                       ("scenario-3", "px4", 2), ("scenario-3", "ardupilot", 3)])
def test_end_to_end_matches_the_simulation_where_the_policy_moves_most(run_demo_json, tmp_path, name, flavour, seed):
    mission = short_mission(tmp_path, name)
    out = run_demo_json("--mission", str(mission), "--flavour", flavour, "--seed", str(seed))
    assert out["run"]["mission"] == name
    assert_matches_the_simulation(out)


# The shipped mission as it is (episodes of 50-100 min): one seed per flavour, so that the suite also
# checks the match over a whole mission's worth of transit and charging, not only over the short
# episodes above.
@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_full_length_mission_matches_the_simulation(run_demo_json, flavour):
    mission = ROOT / "mission_configs" / "scenario-1.yaml"
    out = run_demo_json("--mission", str(mission), "--flavour", flavour, "--seed", "0")
    assert out["run"]["mission"] == "scenario-1" and out["sim"]["flying_time_min"][0] > 50.0
    assert_matches_the_simulation(out)
