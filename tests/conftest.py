"""Suite-wide hooks: at the very end, whether the SITL-marked tests ran, then the number of reruns.

No test is rerun today (the end-to-end flights run in lockstep), but pytest-rerunfailures is
installed, and a rerun (a ``flaky`` mark, ``--reruns``) must never hide: pytest's own summary line
says "N rerun" when there were any; the ``reruns: N`` line says it also when there were none, so
that a reader of ``make test`` never has to guess.
"""

from __future__ import annotations

import pytest


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    _report_sitl(terminalreporter)
    reruns = terminalreporter.stats.get("rerun", [])
    names = sorted({r.nodeid for r in reruns})
    terminalreporter.write_line(f"reruns: {len(reruns)}" + (f" ({', '.join(names)})" if names else ""))


def _report_sitl(tr) -> None:
    sitl = {"passed": 0, "failed": 0, "skipped": 0}
    reasons: set[str] = set()
    for kind in ("passed", "failed", "skipped", "error"):
        for rep in tr.stats.get(kind, []):
            if "sitl" not in getattr(rep, "keywords", {}):
                continue
            sitl["failed" if kind == "error" else kind] += 1
            if kind == "skipped" and isinstance(rep.longrepr, tuple):
                reasons.add(str(rep.longrepr[2]).removeprefix("Skipped: "))
    total = sum(sitl.values())
    if total == 0:
        return
    if sitl["skipped"]:
        tr.write_sep("!", f"SITL SUITE DID NOT RUN: {sitl['skipped']} of {total} SITL tests skipped (not passed)",
                     yellow=True, bold=True)
        for r in sorted(reasons):
            tr.write_line(f"  {r}")
    else:
        tr.write_sep("=", f"SITL suite ran: {sitl['passed']} passed, {sitl['failed']} failed", bold=True)


def pytest_collection_modifyitems(config, items):
    """Every SITL test on one xdist worker, one at a time (make test runs --dist loadgroup): each
    simulator takes most of a core, and the machine has two."""
    for item in items:
        if item.get_closest_marker("sitl") is not None:
            item.add_marker(pytest.mark.xdist_group("sitl"))
