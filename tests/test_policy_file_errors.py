"""Every policy-file error: corrupt, truncated, pickled object, NaN/inf, wrong shape, checksum, other mission."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from companion.core.errors import UserError
from companion.core.mission import load_mission
from companion.core.policy_file import FORMAT_NAME, FORMAT_VERSION, load_policy, q_sha256, save_policy

ROOT = Path(__file__).resolve().parents[1]
SCEN1 = load_mission(ROOT / "mission_configs" / "scenario-1.yaml")
SCEN2 = load_mission(ROOT / "mission_configs" / "scenario-2.yaml")
TRAINING = {"protocol": "test", "seed": 0}


def _q(mission, seed=0) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(mission.n_states, 9))


def _raw(path: Path, q, meta, **extra) -> Path:
    """Write an npz by hand (bypassing save_policy's checks) to forge broken files."""
    with open(path, "wb") as f:
        np.savez(f, q=q, meta=np.array(json.dumps(meta) if isinstance(meta, dict) else meta), **extra)
    return path


def _meta(mission, q) -> dict:
    return {"format": FORMAT_NAME, "version": FORMAT_VERSION, "mission": mission.name,
            "fingerprint": mission.fingerprint(), "training": TRAINING, "q_sha256": q_sha256(q)}


@pytest.fixture()
def good(tmp_path) -> Path:
    return save_policy(tmp_path / "good.npz", _q(SCEN1), SCEN1, TRAINING)


def test_good_file_round_trips(good):
    pol = load_policy(good, SCEN1)
    assert np.array_equal(pol.q, _q(SCEN1)) and pol.meta["training"] == TRAINING


def test_written_file_has_the_umask_mode_not_the_temp_files(good):
    """Written through a mkstemp temp file (mode 0600), the policy ends with the mode any new file gets."""
    import os

    umask = os.umask(0)
    os.umask(umask)
    assert good.stat().st_mode & 0o777 == 0o666 & ~umask


def test_same_policy_same_bytes(tmp_path, monkeypatch):
    """The file holds no write time: the same table saved twice is the same file, byte for byte."""
    a = save_policy(tmp_path / "a.npz", _q(SCEN1), SCEN1, TRAINING)
    an_hour_on = time.time() + 3600.0
    monkeypatch.setattr(time, "time", lambda: an_hour_on)  # the clock zipfile stamps entries with, moved on
    b = save_policy(tmp_path / "b.npz", _q(SCEN1), SCEN1, TRAINING)
    assert a.read_bytes() == b.read_bytes()
    with np.load(b, allow_pickle=False) as z:  # and numpy still reads it as an ordinary .npz
        assert np.array_equal(z["q"], _q(SCEN1))

def _refused(path, match, mission=SCEN1):
    with pytest.raises(UserError, match=match) as e:
        load_policy(path, mission)
    assert str(path) in str(e.value)


def test_not_found(tmp_path):
    _refused(tmp_path / "none.npz", "not found")


def test_corrupt_garbage(tmp_path):
    p = tmp_path / "garbage.npz"
    p.write_bytes(b"this is not a zip file at all" * 10)
    _refused(p, "corrupt|not a valid")


def test_corrupt_flipped_bytes(good, tmp_path):
    data = bytearray(good.read_bytes())
    mid = len(data) // 2
    data[mid:mid + 64] = bytes(64)  # zero a block inside q's data: CRC of the zip member fails
    p = tmp_path / "flipped.npz"
    p.write_bytes(bytes(data))
    _refused(p, "corrupt|checksum|truncated")


@pytest.mark.parametrize("keep", [0.5, 0.9, 0.99])
def test_truncated(good, tmp_path, keep):
    data = good.read_bytes()
    p = tmp_path / "cut.npz"
    p.write_bytes(data[: int(len(data) * keep)])
    _refused(p, "corrupt or truncated")


def test_pickled_object_in_q(tmp_path):
    q = np.empty((SCEN1.n_states, 9), dtype=object)
    q[:] = 0.0
    p = _raw(tmp_path / "pickle.npz", q, {"format": FORMAT_NAME})
    _refused(p, "pickled object")


def test_pickled_object_in_meta(tmp_path):
    q = _q(SCEN1)
    p = tmp_path / "pickle_meta.npz"
    with open(p, "wb") as f:
        np.savez(f, q=q, meta=np.array([{"format": FORMAT_NAME}], dtype=object))
    _refused(p, "pickled object")


def test_extra_pickled_member_is_never_loaded(tmp_path):
    # An extra object member next to valid q/meta: never unpickled (load touches only q and meta).
    q = _q(SCEN1)
    p = _raw(tmp_path / "extra.npz", q, _meta(SCEN1, q), evil=np.array([object()], dtype=object))
    assert load_policy(p, SCEN1).q.shape == q.shape


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite(tmp_path, bad):
    q = _q(SCEN1)
    q[17, 3] = bad
    p = _raw(tmp_path / "nonfinite.npz", q, _meta(SCEN1, q))  # checksum of the bad q: only NaN/inf is wrong
    _refused(p, "NaN or inf")


@pytest.mark.parametrize("shape", [(1125, 8), (1125,), (1125, 9, 1)])
def test_wrong_shape(tmp_path, shape):
    q = np.zeros(shape)
    _refused(_raw(tmp_path / "shape.npz", q, _meta(SCEN1, q)), "shape")


def test_wrong_number_of_states(tmp_path):
    q = np.zeros((1124, 9))
    _refused(_raw(tmp_path / "states.npz", q, _meta(SCEN1, q)), "1124 states")


def test_wrong_dtype(tmp_path):
    q = np.zeros((SCEN1.n_states, 9), dtype=np.float32)
    _refused(_raw(tmp_path / "f32.npz", q, _meta(SCEN1, q)), "float64")


def test_checksum_mismatch(tmp_path):
    q = _q(SCEN1)
    meta = _meta(SCEN1, q)
    q2 = q.copy()
    q2[0, 0] += 1e-9  # altered after the checksum was taken
    _refused(_raw(tmp_path / "sum.npz", q2, meta), "checksum mismatch")


def test_another_mission(tmp_path):
    p = save_policy(tmp_path / "s2.npz", _q(SCEN2), SCEN2, TRAINING)
    with pytest.raises(UserError, match="another mission") as e:
        load_policy(p, SCEN1)
    assert "ruav_cells" in str(e.value)  # says what differs
    assert load_policy(p).q.shape == (SCEN2.n_states, 9)  # fine without a mission to match


@pytest.mark.parametrize("field, value, match", [
    ("format", "something-else", "format is"),
    ("version", 99, "version 99"),
])
def test_wrong_format_or_version(tmp_path, field, value, match):
    q = _q(SCEN1)
    meta = _meta(SCEN1, q) | {field: value}
    _refused(_raw(tmp_path / "fmt.npz", q, meta), match)


def test_missing_meta_and_bad_json(tmp_path):
    p = tmp_path / "nometa.npz"
    with open(p, "wb") as f:
        np.savez(f, q=_q(SCEN1))
    _refused(p, "expected arrays 'q' and 'meta'")
    _refused(_raw(tmp_path / "badjson.npz", _q(SCEN1), "{not json"), "not valid JSON")
    q = _q(SCEN1)
    meta = _meta(SCEN1, q)
    del meta["q_sha256"]
    _refused(_raw(tmp_path / "nosum.npz", q, meta), "lacks 'q_sha256'")


def test_cli_refuses_bad_policy_exit_2(tmp_path):
    p = save_policy(tmp_path / "s2.npz", _q(SCEN2), SCEN2, TRAINING)
    r = subprocess.run(
        [sys.executable, "-m", "sim.cli", "simulate", "--mission", str(ROOT / "mission_configs" / "scenario-1.yaml"),
         "--policy", str(p), "--batteries", "80,70,90", "--start-cell", "1,1"],
        check=False, capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "another mission" in r.stderr and str(p) in r.stderr
