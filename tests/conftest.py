"""Suite-wide hooks: say at the very end whether the SITL-marked tests ran."""

from __future__ import annotations


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    sitl = {"passed": 0, "failed": 0, "skipped": 0}
    reasons: set[str] = set()
    for kind in ("passed", "failed", "skipped", "error"):
        for rep in terminalreporter.stats.get(kind, []):
            if "sitl" not in getattr(rep, "keywords", {}):
                continue
            sitl["failed" if kind == "error" else kind] += 1
            if kind == "skipped" and isinstance(rep.longrepr, tuple):
                reasons.add(str(rep.longrepr[2]).removeprefix("Skipped: "))
    total = sum(sitl.values())
    if total == 0:
        return
    tr = terminalreporter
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
    import pytest

    for item in items:
        if item.get_closest_marker("sitl") is not None:
            item.add_marker(pytest.mark.xdist_group("sitl"))
