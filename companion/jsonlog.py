"""JSON-lines logs (one JSON object a line) through the standard ``logging`` module.

The companion's flight log and the mock vehicle's event log both write through
:class:`JsonLinesLog`: a ``logging.Logger`` of its own (not in the global hierarchy, so no other
handler sees flight records and no other logger writes into the file) with one handler and the
:class:`JsonLinesFormatter`. Strict JSON: NaN and infinities become ``null``.
"""

from __future__ import annotations

import json
import logging
import math
import sys
from typing import IO, Any


def json_safe(x):
    """JSON-safe: NaN/inf become null (strict JSON readers refuse NaN)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    return x


class JsonLinesFormatter(logging.Formatter):
    """A record whose message is a dict, as one compact JSON line."""

    def format(self, record: logging.LogRecord) -> str:
        return json.dumps(json_safe(record.msg), separators=(",", ":"), default=str)


class _QuietHandler(logging.StreamHandler):
    def handleError(self, record: logging.LogRecord) -> None:
        """A closed stderr or pipe must not stop a flight or a vehicle: the line is lost, nothing else."""


class JsonLinesLog:
    """Write dicts as JSON lines to ``path`` (opened with ``mode``: ``"x"`` never overwrites) or to
    ``stream`` (default stderr), each line flushed as it is written."""

    def __init__(self, stream: IO[str] | None = None, path=None, mode: str = "a", name: str = "tuav"):
        self._own = open(path, mode, encoding="utf-8") if path is not None else None  # noqa: SIM115 - until close()
        self._handler = _QuietHandler(self._own if self._own is not None else (stream or sys.stderr))
        self._handler.setFormatter(JsonLinesFormatter())
        # its own logger, outside the global hierarchy: no other handler sees these records, and
        # one log per flight (or per test) leaves no logger behind in logging's registry
        # A Logger of its own, not logging.getLogger: one per flight log, never shared or cached.
        self._logger = logging.Logger(name, logging.INFO)
        self._logger.propagate = False
        self._logger.addHandler(self._handler)

    def write(self, record: dict[str, Any]) -> None:
        self._logger.info(record)

    def close(self) -> None:
        self._logger.removeHandler(self._handler)
        self._handler.close()
        if self._own is not None:
            self._own.close()
            self._own = None
