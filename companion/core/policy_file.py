"""Policy file format: a ``.npz`` with array ``q`` (float64, states x 9; a fleet's joint table: joint
states x 9^K) and a JSON ``meta`` string.

Written by the offline trainer, read by the companion. Loading never unpickles anything and
refuses a file that is corrupt, truncated, of another format/version, non-finite, the wrong shape,
fails its checksum, or was trained for another mission (fingerprint).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.core.errors import UserError
from companion.core.grid import N_ACTIONS

FORMAT_NAME = "tuav-q-policy"
FORMAT_VERSION = 1
JOINT_ACTION_COUNTS = tuple(N_ACTIONS**k for k in range(1, 5))  # one to four chargers' joint moves


@dataclass(frozen=True)
class Policy:
    q: np.ndarray
    meta: dict[str, Any]
    path: str


def q_sha256(q: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(q, dtype=np.float64).tobytes()).hexdigest()


def save_policy(path: str | Path, q: np.ndarray, mission, training: dict[str, Any]) -> Path:
    """Write atomically (temp file + rename), so an interrupted write never leaves a broken file.

    ``training`` holds the protocol name, its parameters and the seed.
    """
    q = np.ascontiguousarray(q, dtype=np.float64)
    if q.shape != mission.table_shape:
        raise ValueError(f"Q-table shape {q.shape} does not fit mission {mission.table_shape}")
    meta = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "mission": mission.name,
        "fingerprint": mission.fingerprint(),
        "training": training,
        "q_sha256": q_sha256(q),
    }
    return write_npz_atomically(path, meta, q=q)


_FIXED_ZIP_DATE = (1980, 1, 1, 0, 0, 0)  # the earliest date a zip entry can hold


def write_npz_atomically(path: str | Path, meta: dict[str, Any], **arrays: np.ndarray) -> Path:
    """``meta`` (as a JSON string) and ``arrays`` in one .npz, through a temp file and a rename, so an
    interrupted write never leaves a broken file (tables and network policies alike)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f, zipfile.ZipFile(f, "w", zipfile.ZIP_STORED, allowZip64=True) as z:
            for name, arr in {"meta": np.array(json.dumps(meta, sort_keys=True)), **arrays}.items():
                # np.savez would stamp each entry with the current time; a fixed date makes the same
                # policy the same file, byte for byte (the same seed gives the same file).
                entry = zipfile.ZipInfo(f"{name}.npy", date_time=_FIXED_ZIP_DATE)
                with z.open(entry, "w", force_zip64=True) as out:
                    np.lib.format.write_array(out, np.asanyarray(arr), allow_pickle=False)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 would make a policy file private to its writer
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load_policy(path: str | Path, mission=None) -> Policy:
    """Load and verify; with ``mission``, also refuse a policy trained for another mission."""
    p = str(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            names = set(z.files)
            if not {"q", "meta"} <= names:
                raise UserError(f"{p}: not a tuav policy file: expected arrays 'q' and 'meta', found {sorted(names)}")
            q = z["q"]
            meta_arr = z["meta"]
    except UserError:
        raise
    except FileNotFoundError:
        raise UserError(f"{p}: policy file not found") from None
    except ValueError as e:  # numpy refuses object arrays without allow_pickle
        raise UserError(f"{p}: refused: the file holds a pickled object or is not a valid .npz ({e})") from None
    except (OSError, EOFError, zipfile.BadZipFile, KeyError) as e:
        raise UserError(f"{p}: corrupt or truncated policy file ({type(e).__name__}: {e})") from None

    if meta_arr.dtype.kind != "U" or meta_arr.shape != ():
        raise UserError(f"{p}: 'meta' must be a JSON string, "
                        f"got an array of dtype {meta_arr.dtype} shape {meta_arr.shape}")
    try:
        meta = json.loads(str(meta_arr))
    except json.JSONDecodeError as e:
        raise UserError(f"{p}: 'meta' is not valid JSON ({e})") from None
    if not isinstance(meta, dict):
        raise UserError(f"{p}: 'meta' must be a JSON object")
    if meta.get("format") != FORMAT_NAME:
        raise UserError(f"{p}: format is {meta.get('format')!r}, expected {FORMAT_NAME!r}")
    if meta.get("version") != FORMAT_VERSION:
        raise UserError(f"{p}: format version {meta.get('version')!r} is not supported (expected {FORMAT_VERSION})")
    for key in ("fingerprint", "training", "q_sha256"):
        if key not in meta:
            raise UserError(f"{p}: metadata lacks '{key}'")
    if q.dtype != np.float64 or q.ndim != 2 or q.shape[1] not in JOINT_ACTION_COUNTS:
        raise UserError(f"{p}: 'q' must be float64 of shape (states, {N_ACTIONS}) (a fleet's: (states, 9^K)), "
                        f"got {q.dtype} {q.shape}")
    if not np.all(np.isfinite(q)):
        raise UserError(f"{p}: 'q' holds NaN or inf values")
    if q_sha256(q) != meta["q_sha256"]:
        raise UserError(f"{p}: checksum mismatch: 'q' does not match its recorded sha256 (file altered or damaged)")
    if mission is not None:
        check_policy_matches(Policy(q, meta, p), mission)
    return Policy(q=q, meta=meta, path=p)


def check_fingerprint(path: str, meta: dict, mission) -> None:
    """Refuse a policy (table or network) whose recorded mission fingerprint is not ``mission``'s,
    naming every key that differs."""
    want = mission.fingerprint()
    got = meta["fingerprint"]
    if got != want:
        diffs = [k for k in sorted(set(want) | set(got)) if want.get(k) != got.get(k)]
        detail = "; ".join(f"{k}: policy {got.get(k)!r}, mission {want.get(k)!r}" for k in diffs)
        raise UserError(f"{path}: policy was trained for another mission ({mission.source}): {detail}")


def check_policy_matches(policy: Policy, mission) -> None:
    check_fingerprint(policy.path, policy.meta, mission)
    states, moves = mission.table_shape
    if policy.q.shape[1] != moves:
        raise UserError(f"{policy.path}: 'q' has {policy.q.shape[1]} (joint) moves, mission {mission.source} has "
                        f"{moves} ({mission.n_chargers} chargers)")
    if policy.q.shape[0] != states:
        raise UserError(f"{policy.path}: 'q' has {policy.q.shape[0]} states, "
                        f"mission {mission.source} has {states}")
