"""The sweep's point store: one file per finished point, written atomically under its key.

Exactly-once comes from three rules. A point's file is named by its key (a hash of its full
config, sim.experiments.sweeps.spec), so computing a point twice (a retried task, a resumed sweep) writes the
same name with the same content. A file appears whole or not at all (written to a temporary name
in the same folder, flushed, then ``os.replace``d), so an interrupted write leaves no half point.
The results table is assembled from the stored points, one row per point of the spec, so a point
is never lost (a missing one is reported and run again next time) and never counted twice.
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from companion.core.errors import UserError
from sim.experiments.sweeps.spec import LEARNED, Point, canonical_json

SUFFIX = ".npz"


def atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _writer_alive(tmp: Path) -> bool:
    """A temporary file is named .KEY.npz.PID.tmp: is its writer still running?"""
    pid = tmp.name.rsplit(".", 2)[-2]
    if not pid.isdigit() or int(pid) == os.getpid():
        return False
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, someone else's
        return True
    return True


class PointStore:
    def __init__(self, folder: str | Path):
        self.folder = Path(folder)

    def open(self) -> PointStore:
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise UserError(f"{self.folder}: cannot create the sweep's point folder: {e}") from None
        for tmp in self.folder.glob(".*.tmp"):  # left by a write that was killed midway: never a point
            if not _writer_alive(tmp):  # (another sweep on this folder may be writing it right now)
                tmp.unlink(missing_ok=True)
        return self

    def path(self, key: str) -> Path:
        return self.folder / f"{key}{SUFFIX}"

    def finished(self) -> set[str]:
        return {p.name.removesuffix(SUFFIX) for p in self.folder.glob(f"*{SUFFIX}")} if self.folder.is_dir() else set()

    def write(self, record: dict[str, Any]) -> None:
        meta = {k: record[k] for k in ("key", "code", "config", "metrics", "timing")}
        buf = io.BytesIO()
        np.savez(buf, meta=np.array(canonical_json(meta)), **record["arrays"])
        atomic_write_bytes(self.path(record["key"]), buf.getvalue())

    def read(self, key: str) -> dict[str, Any]:
        p = self.path(key)
        try:
            with np.load(p, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                arrays = {k: z[k] for k in z.files if k != "meta"}
        except (OSError, ValueError, KeyError) as e:
            raise UserError(f"{p}: not a readable sweep point ({e}); delete it to compute it again") from None
        if meta.get("key") != key:
            raise UserError(f"{p}: holds point {meta.get('key')!r}, not {key!r}; delete it to compute it again")
        return {**meta, "arrays": arrays}


# ---------------------------------------------------------------- the tidy results table


def _flatten(prefix: str, d: Any, out: dict[str, Any]) -> None:
    if isinstance(d, dict):
        for k in sorted(d):
            _flatten(f"{prefix}.{k}" if prefix else k, d[k], out)
    else:
        out[prefix] = canonical_json(d) if isinstance(d, (list, tuple)) else d


def _paired(y: np.ndarray, base: np.ndarray) -> tuple[float, float]:
    d = y - base
    return float(d.mean()), float(d.std(ddof=1) / np.sqrt(d.size)) if d.size > 1 else float("nan")


def rows(points: list[Point], records: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per point, in the spec's order: labels, metrics, paired differences, full config.

    ``diff_vs_P_min`` / ``se_vs_P_min``: the paired difference to reference policy P of the same
    setting (same mission, same evaluation episodes), when the sweep evaluated P.
    """
    by_setting: dict[str, dict[str, np.ndarray]] = {}
    for pt in points:
        if pt.config["policy"] != LEARNED:
            per_episode = records[pt.key]["arrays"]["episode_mean_min"]
            by_setting.setdefault(pt.setting_key, {})[pt.config["policy"]] = per_episode
    refs = sorted({name for d in by_setting.values() for name in d})
    label_cols: list[str] = []
    for pt in points:
        label_cols += [k for k in pt.labels if k not in label_cols]
    out = []
    for pt in points:
        rec = records[pt.key]
        c = pt.config
        m = rec["metrics"]
        row: dict[str, Any] = {"point": pt.key, "setting": pt.setting_key}
        row.update({k: pt.labels.get(k) for k in label_cols})
        row.update({"policy": c["policy"] if c["policy"] != LEARNED else f"q-{c['learner']['name']}",
                    "seed": c["seed"], "mean_min": m["mean_min"], "se_min": m["se_min"],
                    "harvested_wh_mean": m["harvested_wh_mean"],
                    "training_start_min": m.get("training_start_min"), "training_end_min": m.get("training_end_min"),
                    "training_steps": m.get("training_steps")})
        y = rec["arrays"]["episode_mean_min"]
        for name in refs:
            base = by_setting.get(pt.setting_key, {}).get(name)
            diff, se = _paired(y, base) if base is not None and c["policy"] != name else (None, None)
            row[f"diff_vs_{name}_min"], row[f"se_vs_{name}_min"] = diff, se
        flat: dict[str, Any] = {}
        _flatten("", {"mission": c["mission"], "learner": c["learner"] or {}, "evaluation": c["evaluation"]}, flat)
        row.update(flat)
        row["config"] = canonical_json(c)
        out.append(row)
    return out


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)  # shortest exact form: a row's numbers read back bit for bit
    return str(v)


def write_csv(path: Path, table: list[dict[str, Any]]) -> None:
    cols: list[str] = []
    for r in table:
        cols += [k for k in r if k not in cols]
    if "config" in cols:  # the long JSON last, after every readable column
        cols = [k for k in cols if k != "config"] + ["config"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in table:
        w.writerow([_cell(r.get(k)) for k in cols])
    atomic_write_bytes(path, buf.getvalue().encode())
