"""Progress lines for people (stderr): the one printer the companion and the stand-ins (the demo,
the rUAV emulator) use. Machine-readable records go to the JSON-lines logs (companion.jsonlog)."""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import IO


def printer(prefix: str | Callable[[], str], stream: IO[str] | None = None,
            quiet: bool = False) -> Callable[[str], None]:
    """``say(text)``: one line ``prefix + text`` on ``stream`` (default: stderr at the time of the
    call), flushed at once; ``prefix`` may be a function (e.g. the current vehicle time). With
    ``quiet`` it prints nothing."""
    if quiet:
        return lambda text: None

    def say(text: str) -> None:
        head = prefix() if callable(prefix) else prefix
        print(f"{head}{text}", file=stream or sys.stderr, flush=True)
    return say
