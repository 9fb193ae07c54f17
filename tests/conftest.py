"""Suite-wide reporting: the number of reruns is always the last thing before the summary line.

A few end-to-end flights are marked ``flaky(reruns=1)`` (pytest-rerunfailures): a 2-core machine
under load can stall a process long enough to trip a flight's timing at 40-120x. pytest's own
summary line says "N rerun" when there were any; this line says it also when there were none, so
that a reader of ``make test`` never has to guess.
"""

from __future__ import annotations


def pytest_terminal_summary(terminalreporter):
    reruns = terminalreporter.stats.get("rerun", [])
    names = sorted({r.nodeid for r in reruns})
    terminalreporter.write_line(f"reruns: {len(reruns)}" + (f" ({', '.join(names)})" if names else ""))
