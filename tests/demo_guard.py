"""One end-to-end demo at a time, checked by what the demos do rather than by how a scheduler tags them.

The e2e accuracy demos fly at 40-120x on a 2-core machine; two at once stall each other long enough
to trip their timing (measured in a CI run), so `make test` groups them onto one xdist worker
(``--dist loadgroup``). Whether that grouping holds is a property of pytest-xdist's release, not of
this project, so every demo runs inside :func:`one_demo_at_a_time`: it takes an exclusive, non-
blocking ``flock`` on a file shared by every worker of the session. A second demo that starts while
another runs finds the lock taken and fails at once, naming the one it overlapped.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import time
from collections.abc import Iterator
from pathlib import Path


class DemosOverlap(AssertionError):
    """Two end-to-end demos ran at the same time."""


def shared_lock_path(tmp_path_factory) -> Path:
    """A path every worker of this pytest session sees: xdist gives each worker ``<basetemp>/gwN``."""
    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        base = base.parent
    return base / "e2e-demo.lock"


@contextlib.contextmanager
def one_demo_at_a_time(lock_path: Path, name: str) -> Iterator[None]:
    """Hold the session's demo lock while the body runs; raise DemosOverlap if another demo holds it."""
    with open(lock_path, "a+", encoding="utf-8") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "another demo"
            raise DemosOverlap(f"{name} started while {holder} was still running") from None
        try:
            f.seek(0)
            f.truncate()
            f.write(f"{name} (pid {os.getpid()}, worker {os.environ.get('PYTEST_XDIST_WORKER', '-')}, "
                    f"since {time.strftime('%H:%M:%S')})")
            f.flush()
            yield
        finally:
            f.truncate(0)
            fcntl.flock(f, fcntl.LOCK_UN)
