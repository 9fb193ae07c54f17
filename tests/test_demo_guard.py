"""The one-demo-at-a-time guard (tests/demo_guard.py) fails when two demos really overlap."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from demo_guard import DemosOverlap, one_demo_at_a_time
from polling import wait_until

HOLDER = """
import sys
from pathlib import Path
from demo_guard import one_demo_at_a_time
with one_demo_at_a_time(Path(sys.argv[1]), "the first demo"):
    print("holding", flush=True)
    sys.stdin.readline()  # holds the lock until killed (or told, by a line)
"""


def test_demos_one_after_the_other_pass(tmp_path):
    lock = tmp_path / "demo.lock"
    for i in range(3):
        with one_demo_at_a_time(lock, f"demo {i}"):
            pass


def test_a_second_demo_while_one_runs_in_another_process_fails(tmp_path):
    lock = tmp_path / "demo.lock"
    here = Path(__file__).resolve().parent
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(lock)], cwd=here, stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "holding"
        with pytest.raises(DemosOverlap, match="the second demo started while the first demo"):  # noqa: SIM117
            with one_demo_at_a_time(lock, "the second demo"):
                pytest.fail("the body of an overlapping demo ran")
    finally:
        holder.kill()
        holder.wait(timeout=10)
    # Once the first demo has ended, the next one may start.
    def third_demo_runs() -> bool:
        try:
            with one_demo_at_a_time(lock, "the third demo"):
                return True
        except DemosOverlap:
            return False

    wait_until(third_demo_runs, 10.0, "the lock to be free once the process that held it is dead", 0.05)
