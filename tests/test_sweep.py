"""tuav sweep: points against the same points run one by one, on local processes and on a local Ray
instance (2 CPUs, loopback); a Ray worker killed mid-sweep; an interrupted sweep resumed; bad specs."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from polling import WaitTimeout, wait_until

from sim.cli import main
from sim.experiments.sweeps import batching
from sim.experiments.sweeps.point import run_point
from sim.experiments.sweeps.runner import run_sweep
from sim.experiments.sweeps.spec import LEARNED, expand, load_spec

ROOT = Path(__file__).resolve().parents[1]


def _spec(tmp_path: Path, name: str, training_episodes: int, seeds: int, extra: str = "") -> Path:
    p = tmp_path / f"{name}.yaml"
    p.write_text(f"""
missions:
  s1: {ROOT / 'mission_configs' / 'scenario-1.yaml'}
  s2: {ROOT / 'mission_configs' / 'scenario-2.yaml'}
cases:
  - {{mission: s1}}
  - {{mission: s2, radio.pt_w: 45.0}}
grid:
  radio.separation_m: [1.0, 2.0]
learners: [paper, decay]
seeds: {{start: 3, count: {seeds}}}
policies: [random, static, no-charge]
training: {{episodes: {training_episodes}}}
evaluation: {{episodes: 300, seed: 5}}
{extra}""")
    return p


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _check_rows_one_by_one(out: Path, n_points: int, sample: int | None = None) -> list[dict[str, str]]:
    """Every row's config run alone (in this process, no executor) gives that row's numbers, exactly."""
    table = _read_csv(out / "results.csv")
    assert len(table) == n_points and len({r["point"] for r in table}) == n_points  # none lost, none twice
    for r in table[:sample]:
        alone = run_point(json.loads(r["config"]))
        assert alone["key"] == r["point"]
        for k in ("mean_min", "se_min", "harvested_wh_mean"):
            assert float(r[k]) == alone["metrics"][k], (r["point"], k)
        if alone["config"]["policy"] == LEARNED and "training_end_min" in alone["metrics"]:
            assert float(r["training_end_min"]) == alone["metrics"]["training_end_min"]
    return table


def test_spec_expansion_keys_and_table_columns(tmp_path):
    points = expand(load_spec(_spec(tmp_path, "a", 500, 2)))
    # 2 cases x 2 heights = 4 settings; per setting 2 learners x 2 seeds + 3 reference policies
    assert len(points) == 4 * (2 * 2 + 3)
    assert len({p.key for p in points}) == len(points) and len({p.setting_key for p in points}) == 4
    # the key is the config's: the same spec expands to the same keys; another seed to another key
    assert [p.key for p in expand(load_spec(_spec(tmp_path, "b", 500, 2)))] == [p.key for p in points]
    assert {p.key for p in expand(load_spec(_spec(tmp_path, "c", 500, 3)))} > {p.key for p in points}
    s2 = [p for p in points if p.labels["mission"] == "s2"]
    assert {p.config["mission"]["radio"]["pt_w"] for p in s2} == {45.0}
    assert {p.config["mission"]["radio"]["separation_m"] for p in s2} == {1.0, 2.0}
    assert {p.config["learner"]["episodes"] for p in points if p.config["learner"]} == {500}


def test_points_of_other_code_are_other_points(tmp_path, monkeypatch):
    from sim.experiments.sweeps import spec as spec_module

    points = expand(load_spec(_spec(tmp_path, "a", 500, 1)))
    assert len(spec_module.code_fingerprint()) == 16  # every SCIENCE_MODULES entry found and read
    monkeypatch.setattr(spec_module, "code_fingerprint", lambda: "another-engine")
    assert not {p.key for p in points} & {spec_module.point_key(p.config) for p in points}


def test_local_sweep_rows_match_points_run_one_by_one_and_resume(tmp_path):
    spec = _spec(tmp_path, "local", 400, 2)
    n = len(expand(load_spec(spec)))
    out = tmp_path / "out"
    rep = run_sweep(expand(load_spec(spec)), out, workers=2, progress=False)
    assert (rep.points, rep.ran, rep.already_done) == (n, n, 0)
    table = _check_rows_one_by_one(out, n)
    row = next(r for r in table if r["policy"] == "q-decay")
    assert row["mission.radio.separation_m"] in ("1.0", "2.0") and row["learner.alpha_decay"] == "0.6"
    # paired difference to the no-charge policy of the same setting
    nc = next(r for r in table if r["policy"] == "no-charge" and r["setting"] == row["setting"])
    assert float(row["diff_vs_no-charge_min"]) == pytest.approx(float(row["mean_min"]) - float(nc["mean_min"]))

    # Lose three finished points (and leave a half-written temporary file): the rerun runs exactly those.
    lost = [r["point"] for r in table[::7][:3]]
    for key in lost:
        (out / "points" / f"{key}.npz").unlink()
    gone = subprocess.Popen(["true"])
    gone.wait()
    (out / "points" / f".{lost[0]}.npz.{gone.pid}.tmp").write_bytes(b"half a point, its writer gone")
    busy = out / "points" / f".{lost[1]}.npz.{os.getppid()}.tmp"  # its writer (another sweep) still running
    busy.write_bytes(b"being written")
    before = (out / "results.csv").read_bytes()
    rep = run_sweep(expand(load_spec(spec)), out, workers=1, progress=False)
    assert (rep.ran, rep.already_done) == (3, n - 3)
    assert (out / "results.csv").read_bytes() == before
    assert list((out / "points").glob(".*.tmp")) == [busy]


def test_tasks_filled_by_estimated_cost(tmp_path):
    cheap = expand(load_spec(_spec(tmp_path, "cheap", 200, 10)))  # ~5 ms per point
    dear = expand(load_spec(_spec(tmp_path, "dear", 50_000, 2)))  # ~0.5 s per learned point
    cost = batching.estimated_cost_s
    for points in (cheap, cheap * 50, dear):
        tasks = batching.batches(points, workers=2)
        assert sorted(p.key for t in tasks for p in t) == sorted(p.key for p in points)
        cap = batching.max_points_per_task(points, 2)
        assert cap == -(-len(points) // 8)  # >= 4 tasks per worker
        for t in tasks:
            assert len(t) <= cap and (len(t) == 1 or sum(map(cost, t)) <= batching.TARGET_TASK_S)
    # expensive points: one or two per task; cheap ones share tasks up to the balance cap or the target
    assert max(sum(p.config["policy"] == LEARNED for p in t) for t in batching.batches(dear, 2)) <= 2
    assert len(batching.batches(cheap, 2)[0]) == batching.max_points_per_task(cheap, 2)
    many = batching.batches(cheap * 50, 2)
    assert 1.0 - cost(cheap[0]) * 2 < sum(map(cost, many[0])) <= batching.TARGET_TASK_S
    assert [len(t) for t in batching.batches(cheap, 2, size=5)][:-1] == [5] * (len(cheap) // 5)


def test_ray_sweep_matches_one_by_one_and_a_killed_worker_loses_nothing(tmp_path):
    pytest.importorskip("ray", reason="the cluster extra (make installs it)")
    spec, kill_spec = _spec(tmp_path, "ray", 400, 2), _spec(tmp_path, "kill", 20_000, 3)
    report = tmp_path / "report.json"
    # Ray's servers bind every interface: the Ray instance runs in its own network namespace (only lo).
    cmd = ["unshare", "-n", "--", "sh", "-c", 'ip link set lo up && exec "$0" "$@"', sys.executable,
           str(ROOT / "tests" / "sweep_ray_support.py"), str(spec), str(tmp_path / "ray"), str(kill_spec),
           str(tmp_path / "kill"), str(report)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        _, err = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 0, err.decode()[-3000:]
    rep = json.loads(report.read_text())
    assert rep["node_ips"] == ["127.0.0.1"] and rep["workers"] == 2 and "Ray" in rep["executor"]

    n = len(expand(load_spec(spec)))
    assert rep["ran"] == n
    _check_rows_one_by_one(tmp_path / "ray", n)
    assert (tmp_path / "ray" / "results.csv").read_bytes() == _local_csv(tmp_path, spec)

    # A worker was SIGKILLed while it ran a task, after the first point was stored: Ray ran the task
    # again, and the table still has every point once, with the numbers of the point run alone.
    assert rep["killed"], "no Ray worker was running a task after the first point was stored"
    assert rep["kill_ran"] == rep["kill_points"]
    _check_rows_one_by_one(tmp_path / "kill", rep["kill_points"], sample=4)


def _pool_worker_pids() -> list[int]:
    """This process's spawned pool workers (not the resource tracker)."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
                cmd = (d / "cmdline").read_bytes()
            except (OSError, ValueError, IndexError):
                continue
            if ppid == os.getpid() and b"spawn_main" in cmd:
                pids.append(int(d.name))
    return pids


def test_local_worker_killed_mid_sweep_loses_and_duplicates_nothing(tmp_path, capsys):
    points = expand(load_spec(_spec(tmp_path, "lkill", 12_000, 3)))
    out = tmp_path / "lkill"
    killed: list[int] = []

    def kill_a_worker() -> bool:
        if list((out / "points").glob("*.npz")):
            for pid in _pool_worker_pids()[:1]:
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
        return bool(killed)

    def killer():
        with contextlib.suppress(WaitTimeout):  # the test's assert on `killed` says it
            wait_until(kill_a_worker, 120.0, "a pool worker alive after the first point was stored")

    t = threading.Thread(target=killer, daemon=True)
    t.start()
    rep = run_sweep(points, out, workers=2, batch_size=1, progress=False)
    t.join(timeout=5)
    assert killed, "no pool worker was alive after the first point was stored"
    assert "a worker process died; running the" in capsys.readouterr().err  # the pool broke mid-sweep
    assert rep.ran == len(points)  # every task's records taken once, after the restart too
    _check_rows_one_by_one(out, len(points), sample=4)


def _local_csv(tmp_path: Path, spec: Path) -> bytes:
    out = tmp_path / "local-twin"
    run_sweep(expand(load_spec(spec)), out, workers=1, progress=False)
    return (out / "results.csv").read_bytes()


def _sigint_as_in_a_terminal() -> None:
    """The sweep's SIGINT at its default, as a user's Ctrl-C finds it: a test run started in the
    background (bash `cmd &`, as a CI script may be) ignores SIGINT, the children inherit the
    SIG_IGN, and the sweep would rightly go on (two CI runs failed so: exit 0, not 130)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_interrupted_sweep_resumed_finishes_exactly_the_missing_points(tmp_path):
    spec = _spec(tmp_path, "int", 12_000, 4)
    points = expand(load_spec(spec))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "sim.cli", "sweep", str(spec), "--out", str(out), "--workers", "2",
                             "--batch-size", "1", "--quiet"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            preexec_fn=_sigint_as_in_a_terminal)
    try:
        wait_until(lambda: proc.poll() is not None or list((out / "points").glob("*.npz")), 120.0,
                   "the sweep to store a first point")
        assert proc.poll() is None, "the sweep ended before a point was stored and it could be interrupted"
        proc.send_signal(signal.SIGINT)  # Ctrl-C (to the driver alone; its workers finish their task)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err.decode()
    assert b"Traceback" not in err and b"interrupted" in err
    finished = {p.name.removesuffix(".npz") for p in (out / "points").glob("*.npz")}
    assert 1 <= len(finished) < len(points)
    assert not (out / "results.csv").exists()  # no partial table

    rep = run_sweep(points, out, workers=2, progress=False)
    assert (rep.already_done, rep.ran) == (len(finished), len(points) - len(finished))
    table = _check_rows_one_by_one(out, len(points), sample=0)
    keys = [r["point"] for r in table]
    assert keys == [p.key for p in points]
    one_before = next(r for r in table if r["point"] in finished and r["policy"].startswith("q-"))
    one_after = next(r for r in table if r["point"] not in finished and r["policy"].startswith("q-"))
    for r in (one_before, one_after):
        assert float(r["mean_min"]) == run_point(json.loads(r["config"]))["metrics"]["mean_min"]


@pytest.mark.parametrize(("text", "expected"), [
    ("missions: {s1: nowhere.yaml}\nlearners: [paper]", "nowhere.yaml: mission file not found"),
    ("missions: {s1: M}\nlearners: [paper]\ngrid: {radio.pt: [1.0]}", "'radio.pt' is not a mission key"),
    ("missions: {s1: M}\nlearners: [paper]\ngrid: {radio.pt_w: [1000.0]}", "radio.pt_w: max received power"),
    ("missions: {s1: M}\nlearners: [papr]", "unknown training protocol 'papr'"),
    ("missions: {s1: M}\nlearners: [paper]\ngrid: {learner.alpa: [0.1]}", "learner.alpa: unknown learner key"),
    ("missions: {s1: M}\nlearners: [paper]\nseeds: [1, 1]", "seeds: repeated seeds"),
    ("missions: {s1: M}\nlearners: [paper]\ngrid: {learner.gamma: [0.9, 1.5]}",
     "learner.gamma: expected a value in [0, 1]"),
    ("missions: {s1: M}\npolicies: [oracle, best]", "policies: expected a list of distinct names"),
    ("missions: {s1: M}\nlearnerz: [paper]", "learnerz: unknown key"),
    ("missions: {s1: M}\ncases: [{mission: s3}]", "cases[0].mission: expected one of the missions (s1)"),
    ("missions: [", "not valid YAML"),
    ("missions: {s1: M}\nlearners: [residual]\ngrid: {learner.margin: [0.1]}",
     "learner.margin: not a parameter of the residual learner"),
    ("missions: {s1: M}\nlearners: [dqn]\ngrid: {learner.learning_rate: [-1.0]}",
     "learner.learning_rate: expected a positive number"),
    ("missions: {s1: M}\nlearners: [dqn]\ngrid: {learner.hidden: [8]}", "learner.hidden: expected a list of layer"),
])
def test_bad_spec_one_line_exit_2(tmp_path, capsys, text, expected):
    p = tmp_path / "bad.yaml"
    p.write_text(text.replace(": M}", f": {ROOT / 'mission_configs' / 'scenario-1.yaml'}}}"))
    assert main(["sweep", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert expected in err and str(p) in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_network_learner_sweep_sets_its_hyper_parameters(tmp_path):
    """A network learner in a sweep: ``learner.FIELD`` sets a DQNConfig field (the point's config holds
    the whole config), each point reruns alone to the same numbers and pairs with the reference policies."""
    p = tmp_path / "net.yaml"
    p.write_text(f"""
missions: {{s1: {ROOT / 'mission_configs' / 'scenario-1.yaml'}}}
learners: [residual]
grid: {{learner.learning_rate: [0.001, 0.01]}}
cases: [{{mission: s1, learner.hidden: [8], learner.eval_episodes: 10, learner.eval_every: 4}}]
policies: [oracle]
training: {{episodes: 8}}
evaluation: {{episodes: 40, seed: 2}}
""")
    points = expand(load_spec(p))
    learned = [pt for pt in points if pt.config["policy"] == LEARNED]
    assert len(points) == 3 and len(learned) == 2
    assert {pt.config["learner"]["learning_rate"] for pt in learned} == {0.001, 0.01}
    assert all(pt.config["learner"]["hidden"] == [8] and pt.config["learner"]["episodes"] == 8 for pt in learned)
    assert learned[0].config["learner"]["prior_bonus"] == 1.0  # the residual's own defaults elsewhere
    out = tmp_path / "out"
    run_sweep(points, out, workers=1, progress=False)
    table = _check_rows_one_by_one(out, 3)
    row = next(r for r in table if r["policy"] == "q-residual")
    assert row["learner.learning_rate"] in ("0.001", "0.01") and row["diff_vs_oracle_min"] != ""


def test_cli_argument_errors(tmp_path, capsys):
    spec = _spec(tmp_path, "a", 100, 1)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--workers", "0"]) == 2
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--ray-address", "auto", "--workers", "2"]) == 2
    # nothing listens on the port (a socket bound and closed again; loopback): one line, not minutes of Ray retries
    import socket

    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        port = sk.getsockname()[1]
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--ray-address", f"127.0.0.1:{port}"]) == 2
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--ray-address", "somewhere"]) == 2
    err = capsys.readouterr().err
    assert "--workers: expected a positive number" in err and "--workers: only for local runs" in err
    assert f"--ray-address 127.0.0.1:{port}: no Ray head answers there" in err
    assert "--ray-address: expected auto or HOST:PORT, got 'somewhere'" in err and "Traceback" not in err
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--list"]) == 0
    assert len(capsys.readouterr().out.splitlines()) == len(expand(load_spec(spec)))


def test_tuav_reproduce_is_the_shipped_spec():
    # tuav reproduce's points (from its config.json) are exactly those of
    # `tuav sweep sim/experiments/sweeps/reproduce.yaml`.
    from sim.experiments import reproduce
    from sim.experiments.sweeps import REPRODUCE_SPEC

    config = reproduce.build_config(5, 0, None, 10_000)
    spec_points = expand(load_spec(REPRODUCE_SPEC))
    assert len(spec_points) == 7 * (2 * 5 + 4)
    assert sorted(p.key for p in reproduce.sweep_points(config)) == sorted(p.key for p in spec_points)
    # and the committed run's config is this config (the committed table came from these points)
    committed = json.loads((ROOT / "results" / "config.json").read_text())
    committed.pop("versions")
    assert committed == {k: v for k, v in config.items() if k != "versions"}


def test_gain_figure_from_a_sweep_table(tmp_path, capsys):
    from sim.experiments.sweeps import plot

    spec = tmp_path / "fig.yaml"
    spec.write_text(f"missions: {{s1: {ROOT / 'mission_configs' / 'scenario-1.yaml'}}}\n"
                    "grid: {radio.pt_w: [25.0, 45.0], radio.separation_m: [0.5, 1.0]}\nlearners: [decay]\n"
                    "seeds: [0, 1]\npolicies: [oracle, no-charge]\ntraining: {episodes: 300}\n"
                    "evaluation: {episodes: 100, seed: 0}\n")
    run_sweep(expand(load_spec(spec)), tmp_path / "o", workers=1, progress=False)
    png = tmp_path / "gain.png"
    assert plot.main([str(tmp_path / "o" / "results.csv"), str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # a table without the swept column: one line, exit 2
    assert plot.main([str(tmp_path / "o" / "results.csv"), str(png), "--hue", "battery.levels"]) == 2
    assert "expected columns radio.pt_w, battery.levels" in capsys.readouterr().err


def test_a_worker_with_other_code_is_refused(tmp_path, monkeypatch):
    from companion.core.errors import UserError
    from sim.experiments.sweeps import runner

    points = expand(load_spec(_spec(tmp_path, "other", 100, 1)))
    monkeypatch.setattr(runner, "code_fingerprint", lambda: "the-driver's")  # the worker (here: in-process) differs
    with pytest.raises(UserError, match="runs other tuav code"):
        run_sweep(points, tmp_path / "o", workers=1, progress=False)
    assert not list((tmp_path / "o" / "points").glob("*.npz"))  # nothing of it stored
