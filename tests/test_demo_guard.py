"""The one-demo-at-a-time guard (tests/demo_guard.py) fails when two demos really overlap."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
from demo_guard import DemosOverlap, one_demo_at_a_time

HOLDER = """
import sys, time
from pathlib import Path
from demo_guard import one_demo_at_a_time
with one_demo_at_a_time(Path(sys.argv[1]), "the first demo"):
    print("holding", flush=True)
    time.sleep(30)
"""


def test_demos_one_after_the_other_pass(tmp_path):
    lock = tmp_path / "demo.lock"
    for i in range(3):
        with one_demo_at_a_time(lock, f"demo {i}"):
            pass


def test_a_second_demo_while_one_runs_in_another_process_fails(tmp_path):
    lock = tmp_path / "demo.lock"
    here = Path(__file__).resolve().parent
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(lock)], cwd=here, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "holding"
        with pytest.raises(DemosOverlap, match="the second demo started while the first demo"):  # noqa: SIM117
            with one_demo_at_a_time(lock, "the second demo"):
                pytest.fail("the body of an overlapping demo ran")
    finally:
        holder.kill()
        holder.wait(timeout=10)
    # Once the first demo has ended, the next one may start.
    deadline = time.monotonic() + 10
    while True:
        try:
            with one_demo_at_a_time(lock, "the third demo"):
                break
        except DemosOverlap:
            assert time.monotonic() < deadline, "the lock outlived the process that held it"
            time.sleep(0.05)
