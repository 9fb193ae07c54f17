"""The fault runs on the real autopilots (sim/standins/sitl.py): ArduCopter SITL and PX4 SIH.

Short scenario-1 episodes (initial batteries just above the reserve), each at SPEEDUP:

- ``loss=0.1,latency_ms=50`` through the fault proxy (sim/standins/fault_proxy.py): completes, every
  rUAV's flying time within 0.25 min of ``tuav simulate``, the proxy dropped ~10 % of the frames each
  way;
- a 3 s blackout through the proxy, T inside the episode: the companion's heartbeat failsafe
  within 1.5 s (both of wall time, see BLACKOUT_S), then what the autopilot's parameters dictate:
  ArduCopter (FS_GCS_ENABLE 0) stays in GUIDED holding the last target and the companion takes up
  the stream again ("still in control"); PX4 (COM_OF_LOSS_T 1 s < the blackout, COM_OBL_RC_ACT 5 set
  as the pre-flight check asks) falls back to Hold and the companion re-enters OFFBOARD once the link
  has been stable; completes, flying times as above;
- the companion killed (SIGKILL) after its 2nd decision and restarted: the second one resumes the
  episode (same t0), finds the vehicle as the parameters dictate (ArduCopter: GUIDED; PX4: Hold,
  then re-enters OFFBOARD), completes, its totals within 1 % of the emulator's, flying times as above.

Why the speed-up is modest (4x): the companion's command retries wait ``command_timeout_s`` of wall
time (docs/companion.md); at 10x one lost ARM or TAKEOFF (19 % of them at 10 % loss each way) then
waited 10 vehicle s, ArduCopter disarmed itself meanwhile (it disarms an idle armed vehicle after
10 s) and the takeoff was refused: measured. At 4x a retry is 4 vehicle s, as on a vehicle it is 1 s.
"""

from __future__ import annotations

import math
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

from companion import autopilot as ap
from companion.core import grid
from companion.core.errors import UserError
from companion.core.mission import load_mission
from sim.e2e.demo import (
    DEFAULT_MISSION,
    Children,
    DemoOptions,
    default_policy_path,
    read_json,
    read_jsonl,
    run_demo,
    tuav_argv,
)
from sim.e2e.fault_runs import FAILSAFE_WITHIN_S as FAILSAFE_WITHIN_WALL_S
from sim.standins.sitl import READY_VEHICLE_S, Sitl

SPEEDUP = 4.0
BATTERIES_WH = (21.5, 20.8, 22.0)  # flying times ~1.9, 1.0, 2.5 min: an episode of ~2.5 min
SIM_TOLERANCE_MIN = 0.25
TOTALS_REL_TOL = 0.01
LOSS, LATENCY_MS = 0.1, 50
LOSS_BAND = (0.07, 0.13)  # the proxy's measured drop fraction, each way, for 10 %
# Vehicle seconds after the autopilot's readiness at which the blackout starts: inside the episode
# on both (it starts ~35-45 s after readiness: the companion's start-up, takeoff, transit). Checked.
BLACKOUT_AFTER_READY_S = 80.0
# A blackout of 3 s and a failsafe within 1.5 s, as the companion lives them: in wall time. On a SITL the
# companion flies free-running, and with no message at all vehicle time cannot advance, so it counts a
# silent link as lost after 1.5 s of wall time (docs/companion.md, "Wall time"); a SITL at speed-up S
# lives S vehicle s per wall s. The harness, which chose S, scales the fault and the limit, so that the
# companion sees what it would see at 1x (the companion itself knows no speed-up).
BLACKOUT_S = 3.0
FAILSAFE_SLACK_WALL_S = 0.25  # the companion's loop checks the link a few times a second
KILL_AFTER_DECISION = 2
# PX4: Hold on offboard loss (what the companion's pre-flight check asks for), after PX4's stock
# COM_OF_LOSS_T of 1 s: the SITL's rcS sets it to 1 s x PX4_SIM_SPEED_FACTOR (the same wall time at any
# speed), which would let a 3 s blackout at 4x pass without any fallback.
PX4_PARAMS = {"COM_OBL_RC_ACT": 5, "COM_OF_LOSS_T": 1.0}
RUAV_PORT = 14600  # inside the SITL's namespace
MAX_WALL_S = 400.0  # any one run


def wait_until(pred, wall_s: float):
    """pred()'s first true value within wall_s wall seconds (polled every 0.1 s), else its last."""
    deadline = time.monotonic() + wall_s
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(0.1)
    return pred()


class SitlFlight:
    """The rUAV emulator and companion(s) on a running SITL, started one by one (so that a companion
    can be killed mid-mission and another started), every process inside the SITL's namespace."""

    def __init__(self, sitl: Sitl, log_dir: Path, mission_path: Path = DEFAULT_MISSION,
                 batteries_wh=BATTERIES_WH, speedup: float | None = None, max_wall_s: float = 300.0):
        self.sitl, self.log_dir, self.mission_path = sitl, Path(log_dir), Path(mission_path)
        self.speedup = speedup or sitl.speedup
        self.policy = default_policy_path(load_mission(mission_path))
        self.children = Children()
        self.emu_summary = self.log_dir / "ruavs.json"
        self.emu = self.children.start("ruavs", sitl.nsenter_argv(tuav_argv(
            "ruavs", "--mission", str(mission_path), "--vehicle", sitl.second_url,
            "--link", f"udpout:127.0.0.1:{RUAV_PORT}", "--batteries", ",".join(f"{b:g}" for b in batteries_wh),
            "--speedup", f"{self.speedup:g}", "--summary-json", str(self.emu_summary),
            "--max-wall-s", f"{max_wall_s:g}")), self.log_dir)

    def companion(self, name: str):
        return self.children.start(name, self.sitl.nsenter_argv(tuav_argv(
            "companion", "--policy", str(self.policy), "--mission", str(self.mission_path),
            "--autopilot", self.sitl.companion_url, "--ruav-link", f"udpin:127.0.0.1:{RUAV_PORT}",
            "--log", str(self.log_dir / name))), self.log_dir)

    def flight_log(self, name: str) -> list[dict]:
        return read_jsonl(self.log_dir / name / "flight_log.jsonl")

    def kill_after_decision(self, child, k: int, wall_s: float = 150.0) -> dict:
        """SIGKILL the companion once it has logged decision k; its episode_start record."""
        log = self.log_dir / child.name / "flight_log.jsonl"
        if not wait_until(lambda: any(r.get("type") == "decision" and r.get("k", -1) >= k for r in read_jsonl(log)),
                     wall_s):
            raise RuntimeError(f"{child.name}: no decision {k} within {wall_s:g} s wall:\n"
                               + "\n".join(child.lines[-30:]))
        child.proc.send_signal(signal.SIGKILL)
        child.proc.wait(5)
        return next(r for r in read_jsonl(log) if r.get("event") == "episode_start")

    def stop(self) -> None:
        self.children.stop_all()


def _sim(mission_path: Path, batteries_wh) -> dict:
    """``tuav simulate`` from the SITL run's conditions: the start cell is the one nearest the home."""
    import numpy as np

    from sim.model.episode import simulate_episode

    mission = load_mission(mission_path)
    start = grid.nearest_cell(mission, 0.0, 0.0)
    if mission.deployment.start_cell is not None:
        start = grid.cell_index(*mission.deployment.start_cell, mission.grid.cols)
    out = simulate_episode(mission, str(default_policy_path(mission)), np.asarray(batteries_wh, float), start, seed=0)
    return {"flying_time_min": out["flying_time_min"], "harvested_wh": out["harvested_wh_total"]}


def _sim_gap(e2e_min: list, sim_min: list) -> float:
    if len(e2e_min) != len(sim_min) or any(x is None for x in e2e_min):
        return math.inf
    return max(abs(a - b) for a, b in zip(e2e_min, sim_min, strict=True))


def _ev(out: dict, name: str, after: float = -math.inf) -> dict | None:
    for e in out["e2e"]["events"]:
        t = e.get("t_vehicle_s")
        if e.get("event") == name and e.get("source") == "companion" and isinstance(t, (int, float)) and t >= after:
            return e
    return None


def _count(out: dict, name: str) -> int:
    return sum(1 for e in out["e2e"]["events"] if e.get("event") == name and e.get("source") == "companion")


def check_loss_sitl(out: dict) -> tuple[bool, str]:
    gap = _sim_gap(out["e2e"]["flying_time_min"], out["sim"]["flying_time_min"])
    st = out["run"].get("proxy_stats") or {}
    f = st.get("faults", {})
    from_ap = (st.get("autopilot") or {}).get("received_frames", 0)
    from_comp = (st.get("companion") or {}).get("received_frames", 0)
    frac_out = f.get("dropped_out", 0) / from_ap if from_ap else math.nan
    frac_in = f.get("dropped_in", 0) / from_comp if from_comp else math.nan
    lo, hi = LOSS_BAND
    ok = (out["e2e"]["completed"] and gap <= SIM_TOLERANCE_MIN and lo <= frac_out <= hi and lo <= frac_in <= hi
          and f.get("delayed", 0) > 0)
    return ok, (f"completed={out['e2e']['completed']}, max |e2e - sim| = {gap:.3f} min (limit {SIM_TOLERANCE_MIN}); "
                f"proxy dropped {f.get('dropped_out', 0)} of {from_ap} frames to the companion ({frac_out:.1%}) and "
                f"{f.get('dropped_in', 0)} of {from_comp} to the autopilot ({frac_in:.1%}), "
                f"delayed {f.get('delayed', 0)}; "
                f"companion heartbeat failsafes from lost HEARTBEATs: {_count(out, 'failsafe_heartbeat_lost')}, "
                f"OFFBOARD re-entries: {_reentries(out)}")


def _reentries(out: dict) -> int:
    return sum(1 for e in out["e2e"]["events"] if e.get("event") == "failsafe_cleared"
               and e.get("source") == "companion" and "re-entered" in str(e.get("detail", "")))


def failsafe_setting(events: list[dict], name: str) -> float | None:
    """A failsafe parameter's value as the companion read it before arming (event failsafe_params)."""
    for e in events:
        if e.get("event") == "failsafe_params":
            for st in e.get("settings", []):
                if st.get("param") == name:
                    return st.get("value")
    return None


def check_blackout_sitl(out: dict, autopilot: str, start_s: float, speedup: float) -> tuple[bool, str]:
    blackout_s = BLACKOUT_S * speedup  # vehicle seconds
    # The companion's vehicle clock stands still while the link is silent, so its failsafe carries the
    # vehicle time of the last message before the blackout and the wall time of the silence: it must
    # fire inside the blackout, after at most FAILSAFE_WITHIN_WALL_S (+ one loop's slack) of wall time.
    fs = _ev(out, "failsafe_heartbeat_lost", after=start_s - 1.0)
    silent = None if fs is None else fs.get("silent_wall_s")
    cleared_any = _ev(out, "failsafe_cleared", after=start_s)
    ok = (fs is not None and fs["t_vehicle_s"] <= start_s + blackout_s and silent is not None
          and silent <= FAILSAFE_WITHIN_WALL_S + FAILSAFE_SLACK_WALL_S and cleared_any is not None
          and out["e2e"]["completed"])
    detail = (f"failsafe at {'-' if fs is None else fs['t_vehicle_s']} s after {silent} s of wall silence "
              f"(limit {FAILSAFE_WITHIN_WALL_S:g} + {FAILSAFE_SLACK_WALL_S:g} s), resumed at "
              f"{'-' if cleared_any is None else cleared_any['t_vehicle_s']} s "
              f"({'' if cleared_any is None else cleared_any.get('detail', '')}), completed={out['e2e']['completed']}")
    started = _ev(out, "episode_start")
    over = _ev(out, "mission_over")
    inside = (started is not None and over is not None
              and started["t_vehicle_s"] < start_s and start_s + blackout_s < over["t_vehicle_s"])
    cleared = _ev(out, "failsafe_cleared", after=start_s)
    how = "" if cleared is None else str(cleared.get("detail", ""))
    # What the autopilot's parameters (as the companion read them) dictate. PX4: no setpoint for longer
    # than COM_OF_LOSS_T -> the COM_OBL_RC_ACT fallback (5: Hold), and we re-enter OFFBOARD; shorter ->
    # it stays in OFFBOARD. ArduCopter with FS_GCS_ENABLE 0: no GCS failsafe, GUIDED holds the target.
    events = out["e2e"]["events"]
    if autopilot == "px4":
        of_loss_t, obl = failsafe_setting(events, "COM_OF_LOSS_T"), failsafe_setting(events, "COM_OBL_RC_ACT")
        fallback = of_loss_t is not None and of_loss_t < blackout_s
        want = "re-entered" if fallback else "still in control"
        why = (f"COM_OF_LOSS_T {of_loss_t} s {'<' if fallback else '>='} {blackout_s:g} s, COM_OBL_RC_ACT {obl}: "
               + ("Hold, then OFFBOARD again" if fallback else "stays in OFFBOARD"))
        ok = ok and (not fallback or obl == 5)
    else:
        fs_gcs = failsafe_setting(events, "FS_GCS_ENABLE")
        want, why = "still in control", f"FS_GCS_ENABLE {fs_gcs}: GUIDED holds the last target"
        ok = ok and fs_gcs == 0
    gap = _sim_gap(out["e2e"]["flying_time_min"], out["sim"]["flying_time_min"])
    ok = ok and inside and want in how and gap <= SIM_TOLERANCE_MIN
    return ok, (f"{detail}; blackout inside the episode ({'-' if started is None else started['t_vehicle_s']}"
                f"..{'-' if over is None else over['t_vehicle_s']} s): {inside}; {why}: expected '{want}'; "
                f"max |e2e - sim| = {gap:.3f} min")


def _demo(autopilot: str, faults: str, log_dir: Path, speedup: float, batteries_wh) -> dict:
    t0 = time.monotonic()
    out = run_demo(DemoOptions(autopilot_sitl=autopilot, speedup=speedup, batteries_wh=list(batteries_wh),
                               faults=faults, log_dir=log_dir, timeout_s=MAX_WALL_S,
                               sitl_params=PX4_PARAMS if autopilot == "px4" else None))
    out["run"]["bench_wall_s"] = round(time.monotonic() - t0, 1)
    return out


def loss_run(autopilot: str, log_dir: Path, speedup: float = SPEEDUP, batteries_wh=BATTERIES_WH) -> dict[str, Any]:
    spec = f"loss={LOSS:g},latency_ms={LATENCY_MS:g}"
    out = _demo(autopilot, spec, log_dir, speedup, batteries_wh)
    ok, detail = check_loss_sitl(out)
    return {"name": "loss + latency", "spec": spec, "ok": ok, "detail": detail, "out": out}


def blackout_run(autopilot: str, log_dir: Path, speedup: float = SPEEDUP, batteries_wh=BATTERIES_WH,
                 after_ready_s: float = BLACKOUT_AFTER_READY_S) -> dict[str, Any]:
    start_s = READY_VEHICLE_S[autopilot] + after_ready_s
    spec = f"blackout={start_s:g}:{BLACKOUT_S * speedup:g}"  # vehicle seconds: 3 s of wall time
    out = _demo(autopilot, spec, log_dir, speedup, batteries_wh)
    ok, detail = check_blackout_sitl(out, autopilot, start_s, speedup)
    return {"name": "3 s blackout", "spec": spec, "ok": ok, "detail": detail, "out": out}


def _first_autopilot_mode(tlog: Path, flavour: str) -> str | None:
    """The mode in the first autopilot HEARTBEAT a companion's .tlog holds (what it found)."""
    from companion.mavlink import mavutil

    if not tlog.exists():
        return None
    m = mavutil.mavlink_connection(str(tlog))
    try:
        beats = iter(lambda: m.recv_match(type="HEARTBEAT"), None)
        return next((ap.mode_name(flavour, hb.custom_mode) for hb in beats if ap.flavour_of(hb) is not None), None)
    finally:
        m.close()


def restart_run(autopilot: str, log_dir: Path, speedup: float = SPEEDUP) -> dict[str, Any]:
    """The companion killed after decision KILL_AFTER_DECISION and restarted at once."""
    log_dir = Path(log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    t_wall = time.monotonic()
    with Sitl(autopilot, speedup=speedup) as sitl:
        if autopilot == "px4":
            sitl.set_params(PX4_PARAMS)
        flight = SitlFlight(sitl, log_dir, speedup=speedup, max_wall_s=MAX_WALL_S)
        try:
            first = flight.companion("c1")
            start1 = flight.kill_after_decision(first, KILL_AFTER_DECISION)
            second = flight.companion("c2")
            second.proc.wait(MAX_WALL_S)
            flight.emu.proc.wait(30)
        finally:
            flight.stop()
    s2 = read_json(log_dir / "c2" / "summary.json") or {}
    emu = read_json(flight.emu_summary) or {}
    recs = flight.flight_log("c2")
    resumed = next((r for r in recs if r.get("event") == "episode_resumed"), None)
    in_control = next((r for r in recs if r.get("event") == "in_control"), None)
    found = _first_autopilot_mode(log_dir / "c2" / "flight.tlog", autopilot)
    sim = _sim(DEFAULT_MISSION, BATTERIES_WH)
    e2e_ft = s2.get("flying_time_min") or [None] * len(sim["flying_time_min"])
    emu_ft = [r.get("flying_time_min") for r in emu.get("ruavs", [])]
    gap = _sim_gap(e2e_ft, sim["flying_time_min"])
    ft_match = len(emu_ft) == len(e2e_ft) and all(
        a is not None and b is not None and abs(a - b) <= 0.01 for a, b in zip(e2e_ft, emu_ft, strict=True))
    harvest_ok = bool(emu.get("harvested_wh")) and s2.get("harvested_wh") is not None and math.isclose(
        s2["harvested_wh"], emu["harvested_wh"], rel_tol=TOTALS_REL_TOL)
    # What the vehicle did meanwhile, as its parameters dictate: PX4, left without setpoints for longer
    # than COM_OF_LOSS_T, fell back to COM_OBL_RC_ACT's mode (5: Hold, AUTO.LOITER); ArduCopter (no GCS
    # failsafe) stayed in GUIDED. The gap: from the first companion's last logged record to the
    # second's first (a lower bound: the process start between them takes seconds).
    t1 = [r["t_vehicle_s"] for r in flight.flight_log("c1") if isinstance(r.get("t_vehicle_s"), (int, float))]
    t2 = [r["t_vehicle_s"] for r in recs if isinstance(r.get("t_vehicle_s"), (int, float))]
    gap_s = (min(t2) - max(t1)) if t1 and t2 else None
    events2 = [r for r in recs if r.get("type") == "event"]
    if autopilot == "px4":
        of_loss_t = failsafe_setting(events2, "COM_OF_LOSS_T")
        fell_back = of_loss_t is not None and gap_s is not None and gap_s > of_loss_t
        want_mode = "AUTO.LOITER" if fell_back else "OFFBOARD"
        why = f"{'-' if gap_s is None else f'{gap_s:.1f}'} s without setpoints, COM_OF_LOSS_T {of_loss_t} s"
    else:
        want_mode, why = "GUIDED", f"FS_GCS_ENABLE {failsafe_setting(events2, 'FS_GCS_ENABLE')}"
    ok = (second.proc.returncode == 0 and bool(s2.get("completed")) and resumed is not None
          and resumed["t0_ms"] == start1["t0_ms"] and found == want_mode and in_control is not None
          and ft_match and harvest_ok and gap <= SIM_TOLERANCE_MIN)
    detail = (f"killed after decision {KILL_AFTER_DECISION} (episode t0 {start1['t0_ms'] / 1000:g} s); the restarted "
              f"companion found {found} (expected {want_mode}: {why}), resumed t0 "
              f"{'-' if resumed is None else resumed['t0_ms'] / 1000:} s at decision "
              f"{'-' if resumed is None else resumed['next_decision']}, exit {second.proc.returncode}, "
              f"completed={s2.get('completed')}; harvested {s2.get('harvested_wh')} Wh vs the emulator's "
              f"{emu.get('harvested_wh')} Wh (limit {TOTALS_REL_TOL:.0%}); flying times = emulator's: {ft_match}; "
              f"max |e2e - sim| = {gap:.3f} min")
    out = {"e2e": {"flying_time_min": e2e_ft, "harvested_wh": s2.get("harvested_wh"),
                   "completed": bool(s2.get("completed"))},
           "sim": sim, "run": {"speedup": speedup, "autopilot_sitl": autopilot,
                               "bench_wall_s": round(time.monotonic() - t_wall, 1)}}
    return {"name": "companion killed and restarted", "spec": f"SIGKILL after decision {KILL_AFTER_DECISION}",
            "ok": ok, "detail": detail, "out": out}


RUNS = {"loss": loss_run, "blackout": blackout_run, "restart": restart_run}


def sitl_fault_runs(autopilot: str, log_dir: Path, only: tuple[str, ...] | None = None,
                    speedup: float = SPEEDUP) -> list[dict[str, Any]]:
    """The SITL fault runs on one autopilot; one row per run (name, spec, ok, detail, out). A run that
    could not go to its end (the SITL did not start, a process hung) is a FAIL row saying why."""
    rows = []
    for name in only or tuple(RUNS):
        t0 = time.monotonic()
        try:
            rows.append(RUNS[name](autopilot, Path(log_dir) / name, speedup=speedup))
        except (RuntimeError, UserError, OSError, subprocess.TimeoutExpired) as e:
            rows.append({"name": name, "spec": "-", "ok": False, "detail": f"did not run to its end: {e}"[:400],
                         "out": {"e2e": {"flying_time_min": []}, "sim": {"flying_time_min": []},
                                 "run": {"speedup": speedup, "bench_wall_s": round(time.monotonic() - t0, 1)}}})
    return rows

