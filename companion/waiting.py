"""Waiting for input: the one bounded wait on a set of sockets that the companion's loops and the
stand-ins' (mock vehicle, rUAV emulator) all use."""

from __future__ import annotations

import select
import time
from collections.abc import Callable, Iterable


def wait_readable(fds: Iterable[int | None], timeout_s: float, sleep: Callable[[float], None] = time.sleep,
                  idle_s: float | None = None) -> None:
    """Return once one of ``fds`` is readable, or after ``timeout_s`` (at once if <= 0). With no
    descriptor (a connection kind without one, or a test's fake link) sleep instead, at most
    ``idle_s``. A socket closed under us or a signal ends the wait early, after a sleep, so that
    a loop polling again does not spin."""
    if timeout_s <= 0:
        return
    pause = timeout_s if idle_s is None else min(timeout_s, idle_s)
    fds = [fd for fd in fds if fd is not None]
    if not fds:
        sleep(pause)
        return
    try:
        select.select(fds, [], [], timeout_s)
    except (InterruptedError, ValueError, OSError):
        sleep(pause)
