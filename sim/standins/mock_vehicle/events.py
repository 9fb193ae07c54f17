"""Vehicle events (mode changes, arming, faults, bad input) as JSON lines with vehicle times.

One object per line: ``{"t": <vehicle s>, "src": "mock_vehicle", "event": <kind>, ...}``. Written
(through companion.jsonlog, the standard logging module) to stderr by default or to
``--events FILE``; the demo reads them to report what happened. Never contains a signing key.
"""

from __future__ import annotations

import threading
from typing import IO

from companion.jsonlog import JsonLinesLog


class EventLog:
    def __init__(self, stream: IO[str] | None = None, path: str | None = None, keep: bool = True):
        self._lines = JsonLinesLog(stream=stream, path=path, mode="a", name="tuav.mock_vehicle")
        self._lock = threading.Lock()
        self.keep = keep
        self.records: list[dict] = []  # kept in memory too, for tests and summaries

    def __call__(self, kind: str, t_s: float, /, **fields) -> None:
        rec = {"t": round(float(t_s), 4), "src": "mock_vehicle", "event": kind}
        rec.update((k, v) for k, v in fields.items() if k not in rec)  # the three keys above always win
        with self._lock:
            if self.keep:
                self.records.append(rec)
            self._lines.write(rec)

    def of_kind(self, kind: str) -> list[dict]:
        with self._lock:
            return [r for r in self.records if r["event"] == kind]

    def close(self) -> None:
        self._lines.close()


class NullLog(EventLog):
    """Keeps records in memory only (for tests)."""

    def __init__(self):
        super().__init__(stream=_Devnull())


class _Devnull:
    def write(self, s: str) -> int:
        return len(s)

    def flush(self) -> None:
        pass
