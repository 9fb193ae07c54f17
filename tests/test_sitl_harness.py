"""The SITL harness (sim/standins/sitl.py): start, readiness, the network namespace, stop, cleanup."""

from __future__ import annotations

import os
import socket

import pytest

from companion.core.errors import UserError
from sim.standins import sitl as sitl_mod
from sim.standins.sitl import Sitl, find_binaries, missing_reason
from tests.sitl_support import require_sitl


def test_missing_binaries_are_reported_not_run(tmp_path, monkeypatch):
    monkeypatch.setenv("TUAV_SITL_DIR", str(tmp_path))
    monkeypatch.delenv("TUAV_PX4", raising=False)
    monkeypatch.delenv("TUAV_ARDUCOPTER", raising=False)
    assert find_binaries("px4") is None
    assert "not found" in missing_reason("ardupilot")
    with pytest.raises(UserError, match="not found"):
        Sitl("px4").start()
    with pytest.raises(UserError, match="px4 or ardupilot"):
        find_binaries("inav")


def test_env_overrides_one_autopilot(tmp_path, monkeypatch):
    b = tmp_path / "mybuild" / "arducopter"
    b.parent.mkdir()
    b.write_text("#!/bin/sh\n")
    b.chmod(0o755)
    (b.parent / "copter.parm").write_text("")
    monkeypatch.setenv("TUAV_SITL_DIR", str(tmp_path / "nothing-here"))
    monkeypatch.setenv("TUAV_ARDUCOPTER", str(b))
    found = find_binaries("ardupilot")
    assert found is not None and found.binary == b.resolve() and found.data == (b.parent / "copter.parm").resolve()
    assert find_binaries("px4") is None


def _tcp_port_open(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.5)
        return s.connect_ex(("127.0.0.1", port)) == 0


@pytest.mark.sitl
@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_sitl_starts_in_own_namespace_and_stops_clean(autopilot):
    require_sitl(autopilot)
    s = Sitl(autopilot, speedup=10 if autopilot == "ardupilot" else 5)
    with s:
        assert s.ready_line.startswith("READY")
        pid, run_dir = s.pid, s.run_dir
        assert os.readlink(f"/proc/{pid}/ns/net") != os.readlink("/proc/self/ns/net")
        # Only loopback inside the namespace: nothing can leave the machine.
        links = s.in_namespace(lambda: sorted(name for _, name in socket.if_nameindex()))
        assert links == ["lo"]
        # The sim's ports are reachable inside the namespace, not from the host's.
        c = s.mavlink_connection(s.companion_url, source_system=191, source_component=191)
        try:
            hb = c.wait_heartbeat(timeout=10)
            assert hb is not None and hb.get_srcSystem() == s.sysid
        finally:
            c.close()
        if autopilot == "ardupilot":
            assert s.in_namespace(_tcp_port_open, 5763)  # "loopback" here is the sim's own lo
        assert run_dir.is_dir()
    assert not s.alive()
    assert not os.path.exists(f"/proc/{pid}")  # reaped by stop()
    assert not run_dir.exists()
    if autopilot == "px4":
        assert not (sitl_mod.PX4_TMP / f"px4-sock-{s.instance}").exists()


@pytest.mark.sitl
def test_nsenter_child_runs_in_the_sims_namespace():
    require_sitl("ardupilot")
    import subprocess

    with Sitl("ardupilot", speedup=10) as s:
        out = subprocess.run(s.nsenter_argv(["readlink", "/proc/self/ns/net"]), capture_output=True, text=True,
                             timeout=10, check=True).stdout.strip()
        assert out == os.readlink(f"/proc/{s.pid}/ns/net") != os.readlink("/proc/self/ns/net")
