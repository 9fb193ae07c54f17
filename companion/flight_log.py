"""The companion's flight log directory: never overwrites anything.

``DIR/flight_log.jsonl``: one JSON object a line, ``{"type": "decision", ...}`` per decision
and ``{"type": "event", ...}`` per event (failsafes, pilot override, clamps, hostile input ...),
each with its vehicle time ``t_vehicle_s``. ``DIR/flight.tlog``: every MAVLink frame received and
sent (both links), for MAVExplorer / QGroundControl. ``DIR/summary.json``: the outcome.

``--log DIR`` must not exist yet or be empty; the default is ``./flight-logs/<UTC time>/``
(with ``-1``, ``-2`` ... appended if that exists already).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

from companion.core.errors import UserError
from companion.jsonlog import JsonLinesLog, json_safe

LOG_NAME = "flight_log.jsonl"
TLOG_NAME = "flight.tlog"
SUMMARY_NAME = "summary.json"


def check_log_dir(path: str | os.PathLike | None) -> Path:
    """The directory to log into, refusing one that already holds anything (checked before flight)."""
    if path is None:
        base = Path("flight-logs") / time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        p, i = base, 0
        while p.exists():
            i += 1
            p = base.with_name(f"{base.name}-{i}")
        return p
    p = Path(path)
    if p.exists():
        if not p.is_dir():
            raise UserError(f"--log {p}: exists and is not a directory")
        if any(p.iterdir()):
            raise UserError(f"--log {p}: directory is not empty; refusing to overwrite an existing flight log "
                            f"(choose a new directory)")
    return p


class FlightLog:
    def __init__(self, directory: Path):
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        if (self.dir / LOG_NAME).exists():  # raced with someone: still never overwrite
            raise UserError(f"{self.dir / LOG_NAME}: exists; refusing to overwrite")
        self._lines: JsonLinesLog | None = JsonLinesLog(path=self.dir / LOG_NAME, mode="x", name="tuav.flight_log")
        self.events: list[dict[str, Any]] = []
        self.tlog_path = self.dir / TLOG_NAME

    def _write(self, rec: dict[str, Any]) -> None:
        if self._lines is not None:
            self._lines.write(rec)

    def decision(self, rec: dict[str, Any]) -> None:
        self._write({"type": "decision", **rec})

    def event(self, kind: str, t_vehicle_s: float | None, **detail) -> dict[str, Any]:
        ev = {"event": kind, "t_vehicle_s": None if t_vehicle_s is None else round(float(t_vehicle_s), 3), **detail}
        self.events.append(ev)
        self._write({"type": "event", **ev})
        return ev

    def record(self, kind: str, **data) -> None:
        self._write({"type": kind, **data})

    def write_summary(self, summary: dict[str, Any]) -> Path:
        p = self.dir / SUMMARY_NAME
        tmp = p.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(json_safe(summary), indent=2) + "\n", encoding="utf-8")
        os.replace(tmp, p)
        return p

    def close(self) -> None:
        if self._lines is not None:
            self._lines.close()
            self._lines = None


def tlog_messages(path: str | os.PathLike, mtype: str):
    """Every message of type ``mtype`` in a .tlog (ours or any other), in file order."""
    from companion.mavlink import mavutil

    mlog = mavutil.mavlink_connection(str(path))
    try:
        while True:
            m = mlog.recv_match(type=mtype)
            if m is None:
                return
            yield m
    finally:
        mlog.close()
