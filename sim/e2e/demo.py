"""End to end on loopback: mock vehicle + rUAV emulator + companion as subprocesses (``tuav demo``).

Ports (all 127.0.0.1, chosen free by the kernel)::

    mock vehicle --udpout--> companion   (autopilot link, like PX4 SITL's onboard port 14540)
    mock vehicle --udpout--> emulator    (the vehicle's second link: LOCAL_POSITION_NED)
    emulator     --udpout--> companion   (the rUAV link: HEARTBEAT/BATTERY_STATUS; EP_START back)

The initial batteries and the start cell come from the seed (``sim.evaluate.charger.sample_conditions``,
episode 0); the mock's home is put over the start cell, so the companion (start cell "nearest after
takeoff") starts the episode there, and the offline simulation (``sim.model.episode.simulate_episode``)
runs from the very same conditions.

Every child runs in its own process group. Whatever happens (end, error, Ctrl-C, SIGTERM), every
group is sent SIGTERM, then SIGKILL after a bounded wait: nothing is left behind.
"""

from __future__ import annotations

import atexit
import contextlib
import json
import math
import os
import select
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from companion.core import grid
from companion.core.errors import UserError
from companion.core.mission import load_mission
from companion.mavlink import mavlink
from companion.progress import printer
from sim.standins.netutil import free_udp_ports

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_MISSION = ROOT / "mission_configs" / "scenario-1.yaml"
TERM_WAIT_S = 3.0
# A safety net should the demo itself be SIGKILLed (no handler runs): the emulator and the mock
# stop by themselves this long after the demo's own timeout.
ORPHAN_GRACE_S = 30.0


def default_policy_path(mission) -> Path:
    """The mission's shipped policy: policies/<name>.npz, else policies/paper-protocol/<name>.npz."""
    for p in (ROOT / "policies" / f"{mission.name}.npz", ROOT / "policies" / "paper-protocol" / f"{mission.name}.npz"):
        if p.exists():
            return p
    raise UserError(f"no shipped policy for mission {mission.name!r} (looked for policies/{mission.name}.npz and "
                    f"policies/paper-protocol/{mission.name}.npz); pass --policy")


# ---------------------------------------------------------------- child processes


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    stderr_path: Path
    thread: threading.Thread | None = None
    lines: list[str] = field(default_factory=list)


class Children:
    """The demo's subprocesses, each in its own process group; ``stop_all`` is idempotent."""

    def __init__(self, progress=None):
        self.children: list[Child] = []
        self._lock = threading.Lock()
        self.progress = progress  # callable(name, line) for a child's stderr line, or None

    def start(self, name: str, argv: list[str], log_dir: Path) -> Child:
        path = log_dir / f"{name}.stderr.log"
        # stdout to a file: a pipe nobody reads would block a chatty child once it is full.
        with open(log_dir / f"{name}.stdout.log", "w", encoding="utf-8") as out:
            proc = subprocess.Popen(argv, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=out,
                                    stderr=subprocess.PIPE, text=True, bufsize=1, start_new_session=True,
                                    env={**os.environ, "PYTHONUNBUFFERED": "1"})
        child = Child(name, proc, path)
        child.thread = threading.Thread(target=self._pump, args=(child,), daemon=True)
        child.thread.start()
        with self._lock:
            self.children.append(child)
        return child

    def _pump(self, child: Child) -> None:
        with open(child.stderr_path, "w", encoding="utf-8") as f:
            for line in child.proc.stderr:
                f.write(line)
                f.flush()
                child.lines.append(line.rstrip("\n"))
                if self.progress is not None:
                    self.progress(child.name, line.rstrip("\n"))

    def stop_all(self) -> None:
        with self._lock:
            live = [c for c in self.children if c.proc.poll() is None]
        for c in live:
            _signal_group(c.proc, signal.SIGTERM)
        deadline = time.monotonic() + TERM_WAIT_S
        for c in live:
            try:
                c.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                _signal_group(c.proc, signal.SIGKILL)
                with contextlib.suppress(subprocess.TimeoutExpired):  # unkillable (zombie parent?): nothing more to do
                    c.proc.wait(TERM_WAIT_S)
        for c in self.children:
            # A child's own children share its group: make sure none survive the leader.
            _signal_group(c.proc, signal.SIGKILL)


def _signal_group(proc: subprocess.Popen, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, sig)  # start_new_session: the group id is the child's pid


def _install_cleanup(children: Children):
    """Stop the children on exit and on SIGINT/SIGTERM/SIGHUP; returns a function restoring the handlers."""
    atexit.register(children.stop_all)
    old = {}

    def handler(signum, _frame):
        children.stop_all()
        raise KeyboardInterrupt

    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        with contextlib.suppress(ValueError):  # not the main thread (tests): atexit + finally still clean up
            old[sig] = signal.signal(sig, handler)

    def restore():
        for sig, h in old.items():
            signal.signal(sig, h)
        atexit.unregister(children.stop_all)

    return restore


# ---------------------------------------------------------------- one run


@dataclass
class DemoOptions:
    mission_path: Path = DEFAULT_MISSION
    flavour: str = "px4"
    seed: int = 0
    speedup: float | None = None  # None: auto_speedup() for this seed's episode
    faults: str | None = None
    signing_key_file: str | None = None
    policy_path: Path | None = None
    log_dir: Path | None = None
    timeout_s: float | None = None  # wall; None: the longest possible episode at this speed-up, plus margin
    verbose: bool = False
    injector: str | None = None  # "unsigned": an unsigned intruder on the companion's autopilot link
    attack_from_s: float = 60.0  # vehicle time the intruder starts
    # Lockstep (companion.lockstep): vehicle time advances only when the emulator and then the
    # companion have handled each tick: deterministic (same seed, same flight log, byte for byte),
    # as fast as the CPUs allow. False: free-running at ``speedup``. A real autopilot (below) has a
    # clock of its own: with one, the demo always runs free.
    lockstep: bool = True
    lockstep_step_s: float = 0.1  # vehicle seconds per tick (each costs two round trips between processes)
    # A real autopilot instead of the mock: "px4" (PX4 SIH) or "ardupilot" (ArduCopter SITL), from
    # sim/standins/sitl.py, in its own network namespace; the companion and the emulator join it.
    autopilot_sitl: str | None = None
    # Parameters set on the SITL (and read back) once it is ready, before the companion starts,
    # e.g. {"COM_OBL_RC_ACT": 5}, what the companion's pre-flight check asks for on PX4.
    sitl_params: dict[str, float] | None = None
    batteries_wh: list[float] | None = None  # initial batteries instead of the seed's draw (short episodes)
    # The mock's home over this cell (index) instead of the start cell: the companion then flies to
    # the start cell after its takeoff (with the mission's deployment.start_cell set).
    mock_home_cell: int | None = None


# A SITL's own speed-up when none is given: modest, the machine's other work shares its cores.
SITL_DEFAULT_SPEEDUP = 5.0
SITL_RUAV_PORT = 14600  # the rUAV link inside the SITL's namespace (no SITL port; nothing else lives there)
# With --faults on a SITL, the companion's autopilot link goes through the fault proxy
# (sim/standins/fault_proxy.py), which takes the SITL's companion port; the companion listens here.
SITL_PROXY_COMPANION_PORT = 14640


def longest_episode_s(mission) -> float:
    """Vehicle seconds of the longest episode the model allows (sim.model.reference.longest_episode_s)."""
    from sim.model import reference as model
    return model.longest_episode_s(model.model_arrays(mission))


# Lockstep: the slowest pace (vehicle s per wall s) a demo is given before its timeout; measured on
# the shared 2-core machine at a load average of 9: 14-32.
LOCKSTEP_MIN_PACE = 5.0


def default_timeout_s(mission, speedup: float) -> float:
    """Wall seconds the longest possible episode needs, plus takeoff, landing and start-up margin."""
    return 30.0 + 1.2 * (longest_episode_s(mission) + 120.0) / speedup


# The demo's own speed-up: 100 (as in SITL's usual -s settings, measured accurate to ~0.005 min),
# raised for long episodes so the flight itself fits in DEMO_FLIGHT_WALL_S and the whole demo, with
# start-up and shut-down, stays under a minute for every seed (the shipped missions' longest
# possible episode, 102.5 min, gives 120).
MIN_AUTO_SPEEDUP = 100.0
DEMO_FLIGHT_WALL_S = 52.0
TAKEOFF_AND_LANDING_S = 60.0  # vehicle seconds beyond the episode: takeoff, OFFBOARD entry, transit, landing


def auto_speedup(episode_s: float) -> float:
    """The lowest multiple of 5, at least MIN_AUTO_SPEEDUP, that flies episode_s (vehicle seconds,
    from the offline simulation) in DEMO_FLIGHT_WALL_S of wall time."""
    need = (episode_s + TAKEOFF_AND_LANDING_S) / DEMO_FLIGHT_WALL_S
    return max(MIN_AUTO_SPEEDUP, 5.0 * math.ceil(need / 5.0))


def warn_if_blackout_hidden(opt: DemoOptions, mission, speedup: float, say) -> None:
    """Free-running, the companion sees a blackout (no message at all, so no vehicle time) only
    after the heartbeat timeout in wall time: at a speed-up a shorter one, in vehicle time,
    passes without a failsafe. Say so rather than let a fault demo look as if it had not worked."""
    from sim.standins.faults import parse_faults

    spec = parse_faults(opt.faults)
    timeout_s = mission.failsafe.heartbeat_timeout_s
    shortest_s = min((dur for _, dur in spec.blackouts), default=None)
    if shortest_s is not None and shortest_s / speedup <= timeout_s:
        say(f"note: free-running at {speedup:g}x the companion notices a blackout only after {timeout_s:g} s of "
            f"wall time ({timeout_s * speedup:g} vehicle s): the {shortest_s:g} s one passes without a failsafe. "
            f"Lockstep (without --free-running) times it in vehicle time.")


def tuav_argv(*args: str) -> list[str]:
    return [sys.executable, "-m", "sim.cli", *args]


def read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None


def read_jsonl(path: Path) -> list[dict]:
    out = []
    try:
        with open(path, encoding="utf-8") as f:
            for line in f:
                try:
                    out.append(json.loads(line))
                except json.JSONDecodeError:
                    continue
    except OSError:
        pass
    return out


@dataclass
class DemoPlan:
    """What ``prepare`` decided before anything starts: the conditions, the comparison, the paths."""

    opt: DemoOptions
    mission: Any
    policy: Path
    batteries: Any
    start_cell: int
    sim: dict
    speedup: float
    timeout_s: float
    log_dir: Path
    ports: tuple[int, int, int]  # companion's autopilot link, emulator's vehicle link, companion's rUAV link
    tap: LinkTap | None = None
    standin_mission: Path | None = None  # the mission file the stand-ins read (a geographic one's local form)

    @property
    def comp_log(self) -> Path:
        return self.log_dir / "companion"

    @property
    def emu_summary(self) -> Path:
        return self.log_dir / "ruavs-summary.json"

    @property
    def mock_events(self) -> Path:
        return self.log_dir / "mock-events.jsonl"

    @property
    def proxy_events(self) -> Path:
        return self.log_dir / "fault-proxy-events.jsonl"


def run_demo(opt: DemoOptions, say=None) -> dict[str, Any]:
    """Fly one mission end to end and simulate it offline from the same conditions; the --json object."""
    say = say or printer("[demo] ")
    wall0 = time.monotonic()
    plan = prepare(opt, say)
    children = Children(_progress_printer(opt.verbose))
    restore = _install_cleanup(children)
    status: dict[str, Any] = {"timed_out": False}
    sitl = None
    try:
        sitl = start_sitl(plan, say)
        if sitl is not None:
            status["sitl"] = {"autopilot": opt.autopilot_sitl, "ready": sitl.ready_line}
        procs = spawn(plan, children, sitl)
        say(f"{'mock vehicle' if sitl is None else opt.flavour + ' SITL'}, rUAV emulator and companion started")
        supervise(plan, procs, status, wall0, say, sitl)
    finally:
        children.stop_all()
        restore()
        if plan.tap is not None:
            plan.tap.close()
        if sitl is not None:
            with contextlib.suppress(OSError):  # keep the autopilot's log beside the others
                shutil.copyfile(sitl.log_path, plan.log_dir / f"{opt.flavour}-sitl.log")
            sitl.stop()
    for c in children.children:
        if c.thread is not None:
            c.thread.join(2.0)
    out = collect(plan, children, status, time.monotonic() - wall0)
    out["run"]["picture"] = write_picture(plan.log_dir, plan.standin_mission or opt.mission_path, plan.policy, say)
    return out


def write_picture(log_dir: Path, mission_path: Path, policy: Path, say) -> str | None:
    """The flight's picture (sim/e2e/flight_picture.py) beside its logs; its path, or None (and why)
    when the flight left too little to draw."""
    from sim.e2e.flight_picture import plot_flight

    try:
        path = plot_flight(log_dir, mission_path=mission_path, policy_path=policy)
    except UserError as e:
        say(f"no flight picture: {e}")
        return None
    except Exception as e:  # noqa: BLE001 - a by-product: it must not cost the run its result
        say(f"no flight picture: {type(e).__name__}: {e}")
        return None
    say(f"flight picture: {path}")
    return str(path)


def prepare(opt: DemoOptions, say) -> DemoPlan:
    """Check everything a user can get wrong (before anything starts), draw the conditions,
    simulate the episode offline (the comparison; its length sets the automatic speed-up)."""
    from companion.core.policy_file import load_policy
    from sim.model.episode import simulate_episode
    from sim.standins.ruav_emulator import initial_batteries_from_seed

    mission = load_mission(opt.mission_path)
    geographic = mission.deployment.origin is not None
    if geographic:  # the stand-ins' and the simulation's local form
        mission = (sitl_local_form(mission, opt.autopilot_sitl) if opt.autopilot_sitl is not None
                   else mock_local_form(mission, opt.flavour))
    if opt.autopilot_sitl is not None:
        if opt.injector:
            raise UserError("--autopilot-sitl: --intruder acts on the mock vehicle's link; not with a SITL")
        if opt.faults:  # applied by the fault proxy, which does link faults only
            from sim.standins.fault_proxy import check_link_faults_only
            from sim.standins.faults import parse_faults

            check_link_faults_only(parse_faults(opt.faults), "--faults with --autopilot-sitl")
        opt.flavour = opt.autopilot_sitl
        opt.lockstep = False  # a real autopilot keeps its own time
    if opt.flavour not in ("px4", "ardupilot"):
        raise UserError(f"--flavour: expected px4 or ardupilot, got {opt.flavour!r}")
    if opt.speedup is not None and not opt.speedup > 0:
        raise UserError(f"--speedup: expected a positive number, got {opt.speedup}")
    policy = Path(opt.policy_path) if opt.policy_path else default_policy_path(mission)
    load_policy(policy, mission)  # refuse a mismatch here, before anything starts
    if opt.signing_key_file is not None:
        from companion.signing import load_signing_key

        load_signing_key(opt.signing_key_file)  # a missing/empty key file is a user error now, not in a child
    batteries, start_cell = initial_batteries_from_seed(mission, opt.seed)
    if opt.batteries_wh is not None:
        if len(opt.batteries_wh) != mission.n_ruavs:
            raise UserError(f"--batteries: expected {mission.n_ruavs} values (one per rUAV), "
                            f"got {len(opt.batteries_wh)}")
        batteries = np.asarray(opt.batteries_wh, dtype=float)
    if opt.autopilot_sitl is not None:
        # A SITL's home is its local origin: the companion's "nearest cell after takeoff" is the
        # cell nearest (0, 0), and the offline simulation starts there too.
        start_cell = grid.nearest_cell(mission, 0.0, 0.0)
    if mission.deployment.start_cell is not None:  # the companion flies to a fixed start cell: so does the sim
        start_cell = grid.cell_index(*mission.deployment.start_cell, mission.grid.cols)
    sim = simulate_episode(mission, str(policy), batteries, start_cell, seed=opt.seed)
    if opt.autopilot_sitl is not None:
        speedup = opt.speedup if opt.speedup is not None else SITL_DEFAULT_SPEEDUP
        # the episode as simulated, plus arming, takeoff, transit and landing; a real autopilot's
        # speed-up is a goal it may fall short of on a loaded machine, hence the factor 2
        timeout_s = opt.timeout_s if opt.timeout_s is not None else (
            60.0 + 2.0 * (60.0 * max(sim["flying_time_min"]) + 2 * TAKEOFF_AND_LANDING_S) / speedup)
    else:
        speedup = opt.speedup if opt.speedup is not None else auto_speedup(60.0 * max(sim["flying_time_min"]))
        if opt.timeout_s is not None:
            timeout_s = opt.timeout_s
        else:  # lockstep runs as fast as the CPUs allow: the timeout only catches a hang
            timeout_s = default_timeout_s(mission, LOCKSTEP_MIN_PACE if opt.lockstep else speedup)
    if opt.faults and not opt.lockstep:
        warn_if_blackout_hidden(opt, mission, speedup, say)
    log_dir = Path(opt.log_dir) if opt.log_dir else Path(tempfile.mkdtemp(prefix="tuav-demo-"))
    log_dir.mkdir(parents=True, exist_ok=True)
    standin_mission = Path(opt.mission_path)
    if geographic:  # the mock and the emulator take the grid in local NED; the companion places it itself
        standin_mission = log_dir / "mission-local.yaml"
        standin_mission.write_text(yaml.safe_dump(mission.to_dict(), sort_keys=False))
    ports = tuple(free_udp_ports(3))
    tap = LinkTap(ports[0], opt.attack_from_s, opt.flavour) if opt.injector == "unsigned" else None
    target = f"{opt.flavour} SITL" if opt.autopilot_sitl else opt.flavour
    say(f"mission {mission.name}, {target}, seed {opt.seed}: batteries "
        f"{[round(float(b), 2) for b in batteries]} Wh, "
        f"start cell {list(grid.cell_rowcol(start_cell, mission.grid.cols))}, "
        + (f"lockstep ({opt.lockstep_step_s:g} s ticks)" if opt.lockstep else f"speedup {speedup:g}")
        + f", logs in {log_dir}")
    return DemoPlan(opt, mission, policy, batteries, start_cell, sim, speedup, timeout_s, log_dir, ports, tap,
                    standin_mission)


SITL_HOME_ALT_AMSL_M = 489.4  # PX4 SIH's default home altitude; any will do (the mission flies above home)


def sitl_home(mission) -> tuple[float, float, float] | None:
    """A geographic mission's SITL starts with its home at the grid's corner (None: a local one)."""
    o = mission.deployment.origin
    return None if o is None else (o.lat, o.lon, SITL_HOME_ALT_AMSL_M)


def sitl_local_form(mission, autopilot: str):
    """A geographic mission on a SITL whose home (and so its EKF origin) is the grid's corner."""
    lat, lon, alt = sitl_home(mission)
    return grid.localise(mission, grid.GlobalOrigin(lat, lon, alt), autopilot).replace(section="deployment",
                                                                                        origin=None)


def mock_local_form(mission, flavour: str):
    """A geographic mission as the mock vehicle places it: in local NED about the mock's EKF origin
    (its reference point), with the flavour's projection, as the companion will from GPS_GLOBAL_ORIGIN."""
    from sim.standins.mock_vehicle.telemetry import REF_ALT_AMSL_M, REF_LAT_DEG, REF_LON_DEG

    origin = grid.GlobalOrigin(REF_LAT_DEG, REF_LON_DEG, REF_ALT_AMSL_M)
    return grid.localise(mission, origin, flavour).replace(section="deployment", origin=None)


def _progress_printer(verbose: bool):
    print_lock = threading.Lock()

    def progress(name: str, line: str) -> None:
        # called from each child's pump thread: one write per line, under a lock (print() writes
        # the text and its newline separately, so two children's lines ran together)
        if verbose or _interesting(name, line):
            with print_lock:
                sys.stderr.write(f"[{name}] {line}\n")
                sys.stderr.flush()
    return progress


def start_sitl(plan: DemoPlan, say):
    """The real autopilot (sim/standins/sitl.py), ready to arm, or None for the mock."""
    opt = plan.opt
    if opt.autopilot_sitl is None:
        return None
    from sim.standins.sitl import Sitl

    say(f"starting {opt.autopilot_sitl} SITL at {plan.speedup:g}x and waiting until it is ready to arm ...")
    sitl = Sitl(opt.autopilot_sitl, speedup=plan.speedup,
                home=sitl_home(load_mission(opt.mission_path))).start()
    say(f"{opt.autopilot_sitl} SITL: {sitl.ready_line}")
    if opt.sitl_params:
        try:
            got = sitl.set_params(opt.sitl_params)
        except RuntimeError as e:
            sitl.stop()
            raise UserError(str(e)) from None
        say(f"{opt.autopilot_sitl} SITL parameters set and read back: {got}")
    return sitl


def spawn(plan: DemoPlan, children: Children, sitl=None) -> tuple[Child, Child, Child | None]:
    """Start the companion, the rUAV emulator and the mock vehicle (in that order: listeners first);
    with a SITL, the companion and the emulator join its network namespace and there is no mock."""
    opt, speedup = plan.opt, plan.speedup
    p_comp, p_emu, p_ruav = plan.ports
    p_mock_to_comp = plan.tap.mock_port if plan.tap is not None else p_comp
    ap_url, emu_vehicle_url = f"udpin:127.0.0.1:{p_comp}", f"udpin:127.0.0.1:{p_emu}"
    if sitl is not None:
        ap_url, emu_vehicle_url, p_ruav = sitl.companion_url, sitl.second_url, SITL_RUAV_PORT
        if opt.faults:
            ap_url = f"udpin:127.0.0.1:{SITL_PROXY_COMPANION_PORT}"

    def wrap(argv: list[str]) -> list[str]:  # the children join a SITL's namespace, if there is one
        return argv if sitl is None else sitl.nsenter_argv(argv)

    sign = ["--signing-key-file", str(opt.signing_key_file)] if opt.signing_key_file else []
    lockstep = ["--lockstep"] if opt.lockstep else []
    companion = children.start("companion", wrap(tuav_argv(
        "companion", "--policy", str(plan.policy), "--mission", str(opt.mission_path),
        "--autopilot", ap_url, "--ruav-link", f"udpin:127.0.0.1:{p_ruav}",
        "--log", str(plan.comp_log), *sign, *lockstep)),
        plan.log_dir)
    emulator = children.start("ruavs", wrap(tuav_argv(
        "ruavs", "--mission", str(plan.standin_mission or opt.mission_path), "--vehicle", emu_vehicle_url,
        "--link", f"udpout:127.0.0.1:{p_ruav}", "--batteries", ",".join(repr(float(b)) for b in plan.batteries),
        "--speedup", f"{speedup:g}", "--summary-json", str(plan.emu_summary),
        "--max-wall-s", f"{plan.timeout_s + ORPHAN_GRACE_S:g}", *sign, *lockstep)), plan.log_dir)
    if sitl is not None:
        if opt.faults:  # after the companion, whose port it sends to
            children.start("fault-proxy", wrap(tuav_argv(
                "fault-proxy", "--autopilot", sitl.companion_url, "--companion",
                f"udpout:127.0.0.1:{SITL_PROXY_COMPANION_PORT}", "--faults", opt.faults,
                "--speedup", f"{speedup:g}", "--seed", str(opt.seed), "--events", str(plan.proxy_events),
                "--max-wall-s", f"{plan.timeout_s + ORPHAN_GRACE_S:g}")), plan.log_dir)
        return companion, emulator, None
    home_cell = plan.start_cell if opt.mock_home_cell is None else opt.mock_home_cell
    home_n, home_e, _ = grid.cell_setpoint_ned(plan.mission, home_cell)
    mock_args = ["mock-vehicle", "--link", f"udpout:127.0.0.1:{p_mock_to_comp}",
                 "--link", f"udpout:127.0.0.1:{p_emu}",
                 "--flavour", opt.flavour, "--speedup", f"{speedup:g}", "--home-ned", f"{home_n},{home_e}",
                 "--mission", str(plan.standin_mission or opt.mission_path), "--events", str(plan.mock_events),
                 "--max-vehicle-s", f"{(plan.timeout_s + ORPHAN_GRACE_S) * speedup:g}", *sign]
    if opt.faults:
        mock_args += ["--faults", opt.faults]
    if opt.lockstep:  # ask the emulator (link 1) first, then the companion (link 0), which reads the emulator
        mock_args += ["--lockstep", "1,0", "--lockstep-step-s", f"{opt.lockstep_step_s:g}"]
    mock = children.start("mock", tuav_argv(*mock_args), plan.log_dir)
    return companion, emulator, mock


def supervise(plan: DemoPlan, procs: tuple[Child, Child, Child | None], status: dict, wall0: float, say,
              sitl=None) -> None:
    """Wait for the companion to finish (or the timeout, or the mock or SITL to die); then give the
    emulator a moment to write its summary. Fills ``status``."""
    companion, emulator, mock = procs
    deadline = wall0 + plan.timeout_s
    while companion.proc.poll() is None:
        if time.monotonic() > deadline:
            status["timed_out"] = True
            say(f"timeout: the companion did not finish within {plan.timeout_s:g} s wall")
            break
        for c in (mock, emulator):
            if c is not None and c.proc.poll() not in (None, 0) and "died" not in status:
                status["died"] = c.name
                say(f"{c.name} exited with code {c.proc.returncode}; see {c.stderr_path}")
        if sitl is not None and not sitl.alive() and "died" not in status:
            status["died"] = "sitl"
            say(f"the {plan.opt.flavour} SITL exited; its log: {sitl.log_path}")
        if status.get("died") in ("mock", "sitl"):
            break
        time.sleep(0.05)
    status["companion_rc"] = companion.proc.poll()
    if plan.tap is not None:
        plan.tap.stop_attack()
    # Let the emulator finish its last reports and write its summary, then stop everyone.
    with contextlib.suppress(subprocess.TimeoutExpired):
        emulator.proc.wait(min(3.0, max(0.5, 5.0 * 3 / plan.speedup)))


def collect(plan: DemoPlan, children: Children, status: dict, wall_s: float) -> dict[str, Any]:
    """The three processes' logs and summaries, beside the offline simulation: the --json object."""
    opt, mission, sim = plan.opt, plan.mission, plan.sim
    comp_summary = read_json(plan.comp_log / "summary.json") or {}
    emu = read_json(plan.emu_summary) or {}
    if not emu:  # no summary file (killed?): the JSON line it prints on stdout, if any
        try:
            emu = json.loads((plan.log_dir / "ruavs.stdout.log").read_text(encoding="utf-8").strip().splitlines()[-1])
        except (OSError, ValueError, IndexError):
            emu = {}
    if plan.tap is not None:
        status["injector"] = plan.tap.result()
    e2e = _e2e_figures(mission, comp_summary, emu, status)
    e2e["events"] = merged_events(plan.comp_log, comp_summary, plan.mock_events, emu, plan.proxy_events)
    return {
        "e2e": e2e,
        "sim": {"flying_time_min": sim["flying_time_min"], "harvested_wh": sim["harvested_wh_total"],
                "n_steps": sim["n_steps"]},
        "run": {
            "mission": mission.name, "flavour": opt.flavour, "autopilot_sitl": opt.autopilot_sitl,
            "seed": opt.seed, "speedup": plan.speedup,
            "faults": opt.faults, "signing": bool(opt.signing_key_file), "policy": str(plan.policy),
            "lockstep": opt.lockstep,
            "battery_wh": [float(b) for b in plan.batteries],
            "start_cell": list(grid.cell_rowcol(plan.start_cell, mission.grid.cols)),
            "wall_s": round(wall_s, 2), "log_dir": str(plan.log_dir),
            "exit_codes": {c.name: c.proc.returncode for c in children.children},
            "mock_stats": stop_record(plan.mock_events), "proxy_stats": stop_record(plan.proxy_events), **status,
        },
    }


def _interesting(name: str, line: str) -> bool:
    """Progress worth showing without --verbose: episode start, rUAVs leaving, failsafes, errors."""
    low = line.lower()
    keys = ("episode_start", "ruav_left", "all_left", "error", "failsafe", "override", "left", "summary",
            "blackout", "refused", "traceback", "takeoff", "offboard", "guided", "landed", "warning")
    return any(k in low for k in keys)


def _e2e_figures(mission, comp: dict, emu: dict, status: dict) -> dict[str, Any]:
    n = mission.n_ruavs
    ft = comp.get("flying_time_min")
    if not (isinstance(ft, list) and len(ft) == n):
        ruavs = comp.get("ruavs")
        if isinstance(ruavs, list) and len(ruavs) == n and all(isinstance(r, dict) for r in ruavs):
            ft = [r.get("flying_time_min") for r in ruavs]
        else:
            ft = [None] * n
    emu_ft = [r.get("flying_time_min") for r in emu.get("ruavs", [])] or [None] * n
    # Completed: the companion says so, exited 0, and the rUAVs really all left (the emulator saw each
    # cross the reserve); not, e.g., the companion giving up on rUAVs whose telemetry went silent.
    all_left = bool(emu.get("ruavs")) and all(not r.get("live", True) for r in emu["ruavs"])
    completed = (bool(comp.get("completed", False)) and status.get("companion_rc") == 0
                 and not status["timed_out"] and all_left)
    return {
        "flying_time_min": ft,
        "harvested_wh": emu.get("harvested_wh"),
        "completed": completed,
        "all_ruavs_left": all_left,
        "emulator_flying_time_min": emu_ft,
        "emulator_harvested_wh": [r.get("harvested_wh") for r in emu.get("ruavs", [])],
        "companion_exit_code": status.get("companion_rc"),
        "pilot_override": bool(comp.get("pilot_override", False)),
        "charger_track": emu.get("charger_track"),
    }


# Mock vehicle log lines that are bookkeeping, not failsafe or fault events.
_MOCK_ROUTINE = ("message_interval", "peer", "param_set", "start", "stop", "lockstep_peer_left")


def stop_record(events_path: Path) -> dict | None:
    """The closing statistics the mock (messages, bad frames, signing rejections) or the fault
    proxy (frames, fault counters) wrote in its last "stop" event, if it did."""
    stop = None
    for rec in read_jsonl(events_path):
        if rec.get("event") == "stop":
            stop = rec
    return stop


def setpoint_times_vehicle_s(log_dir: Path) -> list[float]:
    """time_boot_ms (as s) of every SET_POSITION_TARGET_LOCAL_NED the companion sent, from its .tlog."""
    from companion.mavlink import mavutil

    path = Path(log_dir) / "companion" / "flight.tlog"
    out: list[float] = []
    if not path.exists():
        return out
    mlog = mavutil.mavlink_connection(str(path))
    try:
        while True:
            m = mlog.recv_match(type="SET_POSITION_TARGET_LOCAL_NED")
            if m is None:
                break
            if m.get_srcSystem() != 1:
                out.append(m.time_boot_ms / 1000.0)
    finally:
        mlog.close()
    return out


def merged_events(comp_log: Path, comp: dict, mock_events: Path, emu: dict,
                  proxy_events: Path | None = None) -> list[dict]:
    """Failsafe and fault events with vehicle times: the companion's log, the mock's log (or the
    fault proxy's, on a SITL), the emulator's."""
    events: list[dict] = []
    for rec in read_jsonl(comp_log / "flight_log.jsonl"):
        if rec.get("type") == "event":
            events.append({"source": "companion", **{k: v for k, v in rec.items() if k != "type"}})
    if not events and isinstance(comp.get("events"), list):
        events += [{"source": "companion", **e} for e in comp["events"] if isinstance(e, dict)]
    mock_recs = read_jsonl(mock_events)
    last_summary = max((i for i, r in enumerate(mock_recs) if r.get("event") == "bad_input_summary"), default=None)
    for i, rec in enumerate(mock_recs):
        if rec.get("event") == "bad_input_summary" and i != last_summary:
            continue  # running totals every 10 s: the last one says it all
        rec = dict(rec)
        if "t_vehicle_s" not in rec and isinstance(rec.get("t"), (int, float)):
            rec["t_vehicle_s"] = rec.pop("t")
        if rec.get("event") in _MOCK_ROUTINE:
            continue
        events.append({"source": "mock", **rec})
    for rec in read_jsonl(proxy_events) if proxy_events is not None else []:
        if rec.get("event") not in ("start", "stop"):
            events.append({"source": "proxy", **rec})
    for rec in emu.get("events", []):
        if rec.get("event") in ("episode_start", "ruav_left", "all_left"):
            events.append({"source": "ruavs", **rec})

    def key(e):
        # No vehicle time yet (e.g. the companion's autopilot_found, logged before the first
        # timestamp arrived): it came first. The sort is stable, so such events keep their order.
        t = e.get("t_vehicle_s")
        return t if isinstance(t, (int, float)) else float("-inf")

    return sorted(events, key=key)


# ---------------------------------------------------------------- signing fault run: an unsigned intruder


class LinkTap:
    """A UDP relay on the companion's autopilot link with an unsigned intruder on it.

    The mock sends to the tap (``mock_port``), the tap forwards to the companion's port and the
    companion's replies back to the mock, so the link behaves as before. From vehicle time
    ``attack_from_s`` on, the intruder also writes, from the very same socket, unsigned MAVLink 2
    frames that try to move the vehicle (a position setpoint 200 m away, mode changes, a forced
    disarm, a land command) and, towards the companion, a forged autopilot HEARTBEAT showing a
    manual mode (a false pilot override). With signing on, every one of them must be dropped.
    """

    def __init__(self, companion_port: int, attack_from_s: float, flavour: str, rate_hz_wall: float = 20.0):
        self.companion = ("127.0.0.1", companion_port)
        self.a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.a.bind(("127.0.0.1", 0))
        self.mock_port = int(self.a.getsockname()[1])
        self.b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.b.bind(("127.0.0.1", 0))
        self.mock_addr = None
        self.attack_from_s = attack_from_s
        self.flavour = flavour
        self.period_s = 1.0 / rate_hz_wall
        self.vehicle_s = 0.0
        self.sent_to_vehicle = 0
        self.sent_to_companion = 0
        self.first_attack_s: float | None = None
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self._spoof_gcs = mavlink.MAVLink(_Sink(), srcSystem=191, srcComponent=191)  # pretends to be the companion
        self._spoof_ap = mavlink.MAVLink(_Sink(), srcSystem=1, srcComponent=1)  # pretends to be the autopilot
        self._stop = threading.Event()
        self._next_attack_wall = 0.0
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            r, _, _ = select.select([self.a, self.b], [], [], 0.01)
            if self.a in r:
                try:
                    data, addr = self.a.recvfrom(65536)
                except OSError:
                    data = b""
                if data:
                    self.mock_addr = addr
                    self.b.sendto(data, self.companion)
                    self._track_time(data)
            if self.b in r:
                try:
                    data, _ = self.b.recvfrom(65536)
                except OSError:
                    data = b""
                if data and self.mock_addr is not None:
                    self.a.sendto(data, self.mock_addr)
            now = time.monotonic()
            if self.mock_addr is not None and self.vehicle_s >= self.attack_from_s and now >= self._next_attack_wall:
                self._next_attack_wall = now + self.period_s
                self._attack()

    def _track_time(self, data: bytes) -> None:
        try:
            msgs = self._parser.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - the tap only peeks; a frame it cannot read is not its business
            return
        for m in msgs:
            t = getattr(m, "time_boot_ms", None)
            if isinstance(t, int) and m.get_srcSystem() == 1:
                self.vehicle_s = max(self.vehicle_s, t / 1000.0)

    def _attack(self) -> None:
        if self.first_attack_s is None:
            self.first_attack_s = self.vehicle_s
        g = self._spoof_gcs
        frames = [
            g.set_position_target_local_ned_encode(int(self.vehicle_s * 1000), 1, 1, mavlink.MAV_FRAME_LOCAL_NED,
                                                   0b110111111000, 200.0, 200.0, -40.0, 0, 0, 0, 0, 0, 0, 0, 0),
            g.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0),
            g.command_long_encode(1, 1, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0),
            g.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, _manual_mode(self.flavour), 0, 0, 0, 0, 0),
        ]
        for f in frames:
            self.a.sendto(f.pack(g), self.mock_addr)
            self.sent_to_vehicle += 1
        ap = self._spoof_ap
        autopilot = mavlink.MAV_AUTOPILOT_PX4 if self.flavour == "px4" else mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        hb = ap.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, autopilot,
                                 mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
                                 _manual_mode(self.flavour), mavlink.MAV_STATE_ACTIVE)
        self.b.sendto(hb.pack(ap), self.companion)
        self.sent_to_companion += 1

    def stop_attack(self) -> None:
        self.attack_from_s = float("inf")

    def result(self) -> dict:
        return {"sent_to_vehicle": self.sent_to_vehicle, "sent_to_companion": self.sent_to_companion,
                "first_attack_vehicle_s": self.first_attack_s}

    def close(self) -> None:
        self._stop.set()
        self.thread.join(2.0)
        self.a.close()
        self.b.close()


class _Sink:
    def write(self, _buf) -> None:
        return


def _manual_mode(flavour: str) -> int:
    """custom_mode of a manual mode: PX4 POSCTL (main mode 3 << 16), ArduPilot LOITER (5)."""
    return (3 << 16) if flavour == "px4" else 5
