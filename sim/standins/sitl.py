"""Real autopilots as stand-ins: ArduCopter SITL and PX4 SIH, each in its own network namespace.

Both simulators bind 0.0.0.0 and PX4 sends UDP to fixed ports, so each runs in a fresh network
namespace with only ``lo`` up (``unshare -n``): nothing leaves the machine, and two simulators never
collide on ports. Clients join that namespace:

* a subprocess (the companion, the rUAV emulator, mavsdk_server): ``sitl.nsenter_argv(argv)``,
  i.e. ``nsenter -t PID -n -- argv``;
* a socket of this process (a test's pymavlink connection): ``sitl.in_namespace(fn)`` runs ``fn``
  in a thread that has joined the namespace (``setns``); sockets it creates stay in that namespace
  whichever thread uses them afterwards.

Where the binaries are: ``TUAV_SITL_DIR`` (a folder laid out as ``/work/shared/sitl``:
``ardupilot/arducopter``, ``ardupilot/copter.parm``, ``px4/bin/px4``, ``px4/etc``, ``wait_ready.py``),
else ``../shared/sitl`` beside the checkout, else ``/work/shared/sitl``. ``TUAV_ARDUCOPTER`` (the
arducopter binary; ``copter.parm`` beside it) and ``TUAV_PX4`` (the px4 binary; ROMFS in ``../etc``)
override one autopilot each, for users with their own builds.

Needs root (``unshare -n``, ``nsenter``), ``ip`` (iproute2) and, for PX4, ``bc``.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import os
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from companion.core.errors import UserError

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_SITL_DIRS = (ROOT.parent / "shared" / "sitl", Path("/work/shared/sitl"))
AUTOPILOTS = ("px4", "ardupilot")
CLONE_NEWNET = 0x40000000
STOP_WAIT_S = 5.0
# ArduCopter: readiness takes ~42 s of simulated time; PX4 SIH ~4 s (README of the SITL folder).
READY_VEHICLE_S = {"ardupilot": 42.0, "px4": 5.0}
# PX4 keeps its instance lock and its client socket in /tmp whatever TMPDIR says.
PX4_TMP = Path("/") / "tmp"
ARDUPILOT_HOME = "-35.363261,149.165230,584,353"


@dataclass(frozen=True)
class SitlBinaries:
    """Where one autopilot's files are."""

    autopilot: str
    binary: Path
    data: Path  # ArduCopter: the defaults file (copter.parm); PX4: the ROMFS (etc/)


def _sitl_dir() -> Path | None:
    env = os.environ.get("TUAV_SITL_DIR")
    if env:
        return Path(env)
    for d in DEFAULT_SITL_DIRS:
        if d.is_dir():
            return d
    return None


def find_binaries(autopilot: str) -> SitlBinaries | None:
    """The autopilot's files, or None where they are not all present and executable."""
    if autopilot not in AUTOPILOTS:
        raise UserError(f"--autopilot-sitl: expected px4 or ardupilot, got {autopilot!r}")
    d = _sitl_dir()
    if autopilot == "ardupilot":
        env = os.environ.get("TUAV_ARDUCOPTER")
        binary = Path(env) if env else (d / "ardupilot" / "arducopter" if d else None)
        data = binary.parent / "copter.parm" if binary is not None else None
    else:
        env = os.environ.get("TUAV_PX4")
        binary = Path(env) if env else (d / "px4" / "bin" / "px4" if d else None)
        data = binary.parent.parent / "etc" if binary is not None else None
    if binary is None or not binary.is_file() or not os.access(binary, os.X_OK) or not data.exists():
        return None
    return SitlBinaries(autopilot, binary.resolve(), data.resolve())


def missing_reason(autopilot: str) -> str | None:
    """Why this autopilot's SITL cannot run here (None: it can)."""
    if find_binaries(autopilot) is None:
        where = os.environ.get("TUAV_SITL_DIR") or " or ".join(str(d) for d in DEFAULT_SITL_DIRS)
        return f"{autopilot} SITL binaries not found (looked in {where}; set TUAV_SITL_DIR)"
    if os.geteuid() != 0:
        return "not root: unshare -n / nsenter need root"
    for tool in ("unshare", "nsenter", "ip") + (("bc",) if autopilot == "px4" else ()):
        if shutil.which(tool) is None:
            return f"{tool} not found on PATH"
    return None


def _setns(pid: int) -> None:
    libc = ctypes.CDLL(None, use_errno=True)
    fd = os.open(f"/proc/{pid}/ns/net", os.O_RDONLY)
    try:
        if libc.setns(fd, CLONE_NEWNET) != 0:
            err = ctypes.get_errno()
            raise OSError(err, f"setns into the network namespace of {pid}: {os.strerror(err)}")
    finally:
        os.close(fd)


def _free_px4_instance(limit: int = 8) -> int:
    """The lowest PX4 instance number whose lock (/tmp/px4_lock-N) nobody holds.

    px4 holds a POSIX record lock on it (fcntl F_SETLK, exclusive), which flock() does not see: a
    shared lockf on a read-only descriptor conflicts with it, and needs no write permission.
    """
    for n in range(limit):
        path = PX4_TMP / f"px4_lock-{n}"
        try:
            fd = os.open(path, os.O_RDONLY)
        except FileNotFoundError:
            return n
        try:
            fcntl.lockf(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            fcntl.lockf(fd, fcntl.LOCK_UN)
            return n
        except OSError:
            continue
        finally:
            os.close(fd)
    raise UserError(f"PX4 SITL: instances 0-{limit - 1} are all running on this machine (/tmp/px4_lock-N)")


@dataclass
class Sitl:
    """One running simulator. ``with Sitl("px4", speedup=5) as s:`` starts it, waits until it is
    ready to arm, and stops it (by PID) and removes its working directory on exit."""

    autopilot: str
    speedup: float = 5.0
    ready_timeout_s: float | None = None  # wall; None: from READY_VEHICLE_S and the speed-up
    keep_dir: bool = False
    wait_ready: bool = True  # False: start() returns once the simulator runs (a client checks readiness)
    # (lat, lon, alt AMSL m): the simulated vehicle's home instead of the simulator's default (ArduCopter
    # --home, PX4 PX4_HOME_LAT/LON/ALT); a geographic mission's corner, so that the EKF origin places
    # its grid where the local-NED stand-ins expect it
    home: tuple[float, float, float] | None = None
    pid: int | None = None
    run_dir: Path | None = None
    instance: int = 0
    ready_line: str = ""
    _proc: subprocess.Popen | None = field(default=None, repr=False)
    _log: object = field(default=None, repr=False)

    # ---------------------------------------------------------------- endpoints (inside the namespace)

    @property
    def flavour(self) -> str:
        return self.autopilot

    @property
    def sysid(self) -> int:
        return self.instance + 1 if self.autopilot == "px4" else 1

    @property
    def companion_url(self) -> str:
        """The companion's link: PX4's onboard MAVLink instance, ArduCopter's SERIAL0."""
        if self.autopilot == "px4":
            return f"udpin:127.0.0.1:{14540 + self.instance}"
        return "tcp:127.0.0.1:5760"

    @property
    def second_url(self) -> str:
        """A second link (the rUAV emulator's position feed): PX4's GCS instance, ArduCopter's SERIAL1."""
        return "udpin:127.0.0.1:14550" if self.autopilot == "px4" else "tcp:127.0.0.1:5762"

    @property
    def third_url(self) -> str | None:
        """A third link where there is one (ArduCopter SERIAL2; PX4's GCS port is taken by second_url)."""
        return "tcp:127.0.0.1:5763" if self.autopilot == "ardupilot" else None

    @property
    def log_path(self) -> Path | None:
        return None if self.run_dir is None else self.run_dir / f"{self.autopilot}.log"

    def log_text(self) -> str:
        try:
            return self.log_path.read_text(encoding="utf-8", errors="replace")
        except (OSError, AttributeError):
            return ""

    # ---------------------------------------------------------------- start / stop

    def start(self) -> Sitl:
        why = missing_reason(self.autopilot)
        if why is not None:
            raise UserError(why)
        if not self.speedup > 0:
            raise UserError(f"SITL speed-up: expected a positive number, got {self.speedup}")
        b = find_binaries(self.autopilot)
        self.run_dir = Path(tempfile.mkdtemp(prefix=f"tuav-sitl-{self.autopilot}-"))
        env = dict(os.environ)
        if self.autopilot == "ardupilot":
            home = ARDUPILOT_HOME if self.home is None else ",".join(f"{x:.7f}" for x in self.home) + ",0"
            sim_argv = [str(b.binary), "--model", "+", "--speedup", f"{self.speedup:g}", "--defaults", str(b.data),
                        "-I0", "--home", home, "--wipe", "--serial0", "tcp:0"]
        else:
            self.instance = _free_px4_instance()
            sim_argv = [str(b.binary), "-d", "-i", str(self.instance), str(b.data)]
            env.update(PX4_SIM_MODEL="sihsim_quadx", PX4_SIMULATOR="sihsim")
            if self.home is not None:
                env.update(PX4_HOME_LAT=f"{self.home[0]:.7f}", PX4_HOME_LON=f"{self.home[1]:.7f}",
                           PX4_HOME_ALT=f"{self.home[2]:.2f}")
            if self.speedup != 1:  # set to 1 it changes COM_RC_LOSS_T (the SITL folder's README)
                env["PX4_SIM_SPEED_FACTOR"] = f"{self.speedup:g}"
            else:
                env.pop("PX4_SIM_SPEED_FACTOR", None)
        self._log = open(self.log_path, "w", encoding="utf-8")  # noqa: SIM115 - closed in stop()
        # sh execs the simulator once lo is up, so the PID we get is the simulator's.
        self._proc = subprocess.Popen(
            ["unshare", "-n", "--", "sh", "-c", 'ip link set lo up && exec "$@"', "sh", *sim_argv],  # noqa: S607 - on PATH
            cwd=self.run_dir, env=env, stdin=subprocess.DEVNULL, stdout=self._log, stderr=subprocess.STDOUT,
            start_new_session=True)
        self.pid = self._proc.pid
        try:
            self._wait_exec(b.binary)
            if self.wait_ready:
                self._wait_ready(b)
        except BaseException:
            self.stop()
            raise
        return self

    def _wait_exec(self, binary: Path, timeout_s: float = 10.0) -> None:
        """Until exec has happened, the PID is the launcher, maybe not yet in the new namespace."""
        t0 = time.monotonic()
        while True:
            if self._proc.poll() is not None:
                raise RuntimeError(f"{self.autopilot} SITL exited at start (code {self._proc.returncode}); "
                                   f"log: {self.log_text()[-2000:]}")
            with contextlib.suppress(OSError):
                if os.readlink(f"/proc/{self.pid}/exe") == str(binary):
                    return
            if time.monotonic() - t0 > timeout_s:
                raise RuntimeError(f"{self.autopilot} SITL did not start within {timeout_s:g} s")
            time.sleep(0.02)

    def _wait_ready(self, b: SitlBinaries) -> None:
        timeout = self.ready_timeout_s or (30.0 + 3.0 * READY_VEHICLE_S[self.autopilot] / self.speedup)
        url = "udpin:127.0.0.1:14550" if self.autopilot == "px4" else "tcp:127.0.0.1:5763"
        st = self.in_namespace(wait_ready, url, timeout, lambda: self.alive())
        self.ready_line = f"READY after {st['wall_s']:.1f} s wall, vehicle time {st['vehicle_s']:.1f} s"
        if not st["ready"]:
            raise RuntimeError(f"{self.autopilot} SITL not ready within {timeout:g} s wall: {st}; "
                               f"log tail: {self.log_text()[-1500:]}")

    def stop(self) -> None:
        """SIGTERM to the simulator's PID (both exit within 0.1 s), SIGKILL if it does not; then its files."""
        if self._proc is not None and self._proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self._proc.pid, signal.SIGTERM)
            try:
                self._proc.wait(STOP_WAIT_S)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(self._proc.pid, signal.SIGKILL)
                self._proc.wait(STOP_WAIT_S)
        if self._log is not None:
            self._log.close()
            self._log = None
        if self.autopilot == "px4" and self._proc is not None:
            # The socket px4 leaves behind (the next start would replace it; nobody else uses ours).
            with contextlib.suppress(OSError):
                os.unlink(PX4_TMP / f"px4-sock-{self.instance}")
        if self.run_dir is not None and not self.keep_dir:
            shutil.rmtree(self.run_dir, ignore_errors=True)

    def alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def __enter__(self) -> Sitl:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # ---------------------------------------------------------------- clients in the namespace

    def nsenter_argv(self, argv: list[str]) -> list[str]:
        """argv run inside the simulator's network namespace."""
        if self.pid is None:
            raise RuntimeError("SITL not started")
        return ["nsenter", "-t", str(self.pid), "-n", "--", *argv]

    def in_namespace(self, fn, *args, **kwargs):
        """fn(*args, **kwargs) in a thread that has joined the simulator's network namespace."""
        out: dict = {}

        def body() -> None:
            try:
                _setns(self.pid)
                out["value"] = fn(*args, **kwargs)
            except BaseException as e:  # noqa: BLE001 - re-raised in the caller's thread
                out["error"] = e

        t = threading.Thread(target=body, name=f"netns-{self.pid}", daemon=True)
        t.start()
        t.join()
        if "error" in out:
            raise out["error"]
        return out.get("value")

    def set_params(self, values: dict[str, float], timeout_s: float = 10.0) -> dict[str, float]:
        """Set parameters through the second link (each in the type the autopilot reports for it)
        and read them back; a RuntimeError names any the autopilot did not take."""
        return self.in_namespace(_set_params, self.second_url, self.autopilot, self.sysid, values, timeout_s)

    def mavlink_connection(self, url: str, **kwargs):
        """A pymavlink connection whose socket lives in the simulator's namespace."""
        from companion.mavlink import mavutil

        return self.in_namespace(mavutil.mavlink_connection, url, **kwargs)


def _set_params(url: str, flavour: str, sysid: int, values: dict[str, float], timeout_s: float) -> dict[str, float]:
    from companion import autopilot_params
    from companion.mavlink import mavutil

    c = mavutil.mavlink_connection(url, source_system=250, source_component=190)
    got: dict[str, float] = {}
    try:
        if c.wait_heartbeat(timeout=timeout_s) is None:
            raise RuntimeError(f"{flavour} SITL: no HEARTBEAT on {url} within {timeout_s:g} s")
        for name, value in values.items():
            deadline = time.monotonic() + timeout_s
            ptype = None
            while time.monotonic() < deadline and name not in got:
                if ptype is None:  # its type first (PX4 INT32 parameters are sent bit-cast)
                    c.mav.param_request_read_send(sysid, 1, name.encode(), -1)
                else:
                    c.mav.param_set_send(sysid, 1, name.encode(), autopilot_params.encode(flavour, value, ptype),
                                         ptype)
                m = c.recv_match(type="PARAM_VALUE", blocking=True, timeout=1.0)
                if m is None or m.param_id != name:
                    continue
                v = autopilot_params.decode(flavour, m.param_value, m.param_type)
                if ptype is not None and abs(v - value) <= 1e-6 * max(1.0, abs(value)):
                    got[name] = v
                ptype = m.param_type
            if name not in got:
                raise RuntimeError(f"{flavour} SITL did not take {name} = {value:g} within {timeout_s:g} s")
    finally:
        c.close()
    return got


def wait_ready(url: str, timeout_s: float, alive=lambda: True) -> dict:
    """Until the autopilot on ``url`` is ready to arm, as the SITL folder's wait_ready.py decides:
    its HEARTBEAT, GPS fix_type >= 3, a LOCAL_POSITION_NED and the SYS_STATUS pre-arm health bit.
    Sends a GCS HEARTBEAT and REQUEST_DATA_STREAM (ArduPilot links have no stream rates set) once a
    second. Returns the state seen, with ``ready``; gives up after ``timeout_s`` wall seconds."""
    from companion.mavlink import mavlink, mavutil

    t0 = time.monotonic()
    st = {"ready": False, "hb": False, "gps": 0, "lpos": False, "prearm": False, "vehicle_s": 0.0, "wall_s": 0.0}
    m = None
    while m is None:
        try:
            m = mavutil.mavlink_connection(url, source_system=250, source_component=190, retries=0)
        except OSError:
            if time.monotonic() - t0 > timeout_s or not alive():
                return st
            time.sleep(0.2)
    try:
        hb_sent = 0.0
        while time.monotonic() - t0 < timeout_s and alive():
            if time.monotonic() - hb_sent > 1.0:
                m.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                if st["hb"]:
                    m.mav.request_data_stream_send(m.target_system, m.target_component, 0, 2, 1)
                hb_sent = time.monotonic()
            msg = m.recv_match(blocking=True, timeout=0.5)
            if msg is None or msg.get_srcComponent() != 1:
                continue
            t = msg.get_type()
            if t == "HEARTBEAT" and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
                st["hb"] = True
            elif t == "GPS_RAW_INT":
                st["gps"] = int(msg.fix_type)
            elif t == "LOCAL_POSITION_NED":
                st["lpos"] = True
            elif t == "SYS_STATUS":
                st["prearm"] = bool(msg.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK)
            if hasattr(msg, "time_boot_ms"):
                st["vehicle_s"] = msg.time_boot_ms / 1000.0
            if st["hb"] and st["gps"] >= 3 and st["lpos"] and st["prearm"]:
                st["ready"] = True
                break
    finally:
        m.close()
    st["wall_s"] = round(time.monotonic() - t0, 2)
    return st
