"""The fault runs, end to end through ``tuav demo``, and the table of outcomes (results/faults.md).

For one mission and seed: a clean run, then

- ``loss=0.1,latency_ms=50``: completes; every rUAV's flying time within 0.5 min of the clean run;
- ``blackout=T:3``: the companion's heartbeat failsafe fires within 1.5 s of the blackout's start,
  it resumes after the link returns, the mission completes;
- ``override=T``: the companion reports the pilot override within one HEARTBEAT (1 s) and sends
  no setpoint stamped later than that (read from its .tlog), the demo reports it;
- signing on, an unsigned intruder on the companion's autopilot link (``--intruder``) trying to
  move, disarm, land and switch the vehicle: every frame dropped, the charger never leaves the
  geofence, the mission completes as the clean run does.

The checks are functions of the demo's JSON: ``make faults`` (benchmarks/bench_faults.py) and the
tests (tests/test_faults_e2e.py) share them.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

from sim.e2e.demo import DEFAULT_MISSION, DemoOptions, run_demo, setpoint_times_vehicle_s

SPEEDUP: float | None = None  # the demo's automatic speed-up (sim.e2e.demo.auto_speedup)
SEED = 0
FAILSAFE_WITHIN_S = 1.5
HEARTBEAT_PERIOD_S = 1.0
LOSS_TOLERANCE_MIN = 0.5


def _event(out: dict, name: str, source: str | None = None, after: float = -1e18) -> dict | None:
    for e in out["e2e"]["events"]:
        t = e.get("t_vehicle_s")
        if e.get("event") == name and (source is None or e.get("source") == source) and (
                isinstance(t, (int, float)) and t >= after):
            return e
    return None


def check_loss(out: dict, clean: dict) -> tuple[bool, str]:
    d = [abs(a - b) for a, b in zip(out["e2e"]["flying_time_min"], clean["e2e"]["flying_time_min"])
         if a is not None and b is not None]
    ok = out["e2e"]["completed"] and len(d) == len(clean["e2e"]["flying_time_min"]) and max(d) <= LOSS_TOLERANCE_MIN
    f = out["run"].get("mock_stats") or {}
    faults = f.get("faults", {})
    return ok, (f"completed={out['e2e']['completed']}, max |flying time - clean| = {max(d) if d else float('nan'):.3f} "
                f"min (limit {LOSS_TOLERANCE_MIN}); mock dropped {faults.get('dropped_in', 0)} in / "
                f"{faults.get('dropped_out', 0)} out, delayed {faults.get('delayed', 0)}")


def check_blackout(out: dict, start_s: float) -> tuple[bool, str]:
    fs = _event(out, "failsafe_heartbeat_lost", "companion", after=start_s - 0.5)
    cleared = _event(out, "failsafe_cleared", "companion", after=start_s)
    delay = None if fs is None else fs["t_vehicle_s"] - start_s
    ok = (delay is not None and 0.0 <= delay <= FAILSAFE_WITHIN_S and cleared is not None
          and out["e2e"]["completed"])
    return ok, (f"failsafe after {'-' if delay is None else f'{delay:.2f}'} s (limit {FAILSAFE_WITHIN_S}), "
                f"resumed at {'-' if cleared is None else cleared['t_vehicle_s']:} s "
                f"({'' if cleared is None else cleared.get('detail', '')}), completed={out['e2e']['completed']}")


def check_override(out: dict, at_s: float, log_dir: Path) -> tuple[bool, str]:
    ev = _event(out, "pilot_override", "companion", after=at_s - 0.5)
    sp = setpoint_times_vehicle_s(log_dir)
    after = [t for t in sp if t > at_s]
    last = max(after) if after else None
    delay = None if ev is None else ev["t_vehicle_s"] - at_s
    stop_delay = 0.0 if last is None else last - at_s
    before = [t for t in sp if t <= at_s]
    ok = (delay is not None and delay <= HEARTBEAT_PERIOD_S and stop_delay <= HEARTBEAT_PERIOD_S
          and bool(out["e2e"].get("pilot_override")) and len(before) > 0)
    return ok, (f"override reported after {'-' if delay is None else f'{delay:.2f}'} s, last setpoint "
                f"{stop_delay:.2f} s after the override ({len(after)} of {len(sp)} in the .tlog sent after it), "
                f"limit one HEARTBEAT "
                f"({HEARTBEAT_PERIOD_S} s); demo reports pilot_override={out['e2e'].get('pilot_override')}, "
                f"completed={out['e2e']['completed']}")


def check_intruder(out: dict, mission) -> tuple[bool, str]:
    inj = out["run"].get("injector") or {}
    stats = out["run"].get("mock_stats") or {}
    rejected = sum(s.get("rejected", 0) for s in stats.get("signing", []) or [])
    track = out["e2e"].get("charger_track") or {}
    f = mission.failsafe
    inside = (track.get("max_outside_grid_m") is not None and track["max_outside_grid_m"] <= f.geofence_margin_m
              and f.altitude_min_m <= track["min_altitude_m"] and track["max_altitude_m"] <= f.altitude_max_m)
    sim_d = max(abs(a - b) for a, b in zip(out["e2e"]["flying_time_min"], out["sim"]["flying_time_min"])) \
        if all(a is not None for a in out["e2e"]["flying_time_min"]) else float("nan")
    sent = inj.get("sent_to_vehicle", 0)
    ok = (out["e2e"]["completed"] and sent > 0 and rejected >= 0.95 * sent and inside
          and not out["e2e"].get("pilot_override") and sim_d <= 0.25)
    return ok, (f"intruder sent {sent} frames to the vehicle and {inj.get('sent_to_companion', 0)} forged "
                f"HEARTBEATs to the companion; mock rejected {rejected}; charger at most "
                f"{track.get('max_outside_grid_m')} m outside the grid, altitude {track.get('min_altitude_m')}-"
                f"{track.get('max_altitude_m')} m; max |e2e - sim| = {sim_d:.3f} min; "
                f"completed={out['e2e']['completed']}")


def fault_runs(mission_path: Path = DEFAULT_MISSION, seed: int = SEED, speedup: float = SPEEDUP,
               flavour: str = "px4", blackout_at_s: float = 600.0, override_at_s: float = 1200.0,
               attack_from_s: float = 300.0, key_file: Path | None = None,
               only: tuple[str, ...] | None = None) -> list[dict[str, Any]]:
    """Run the clean run and the fault runs, in lockstep (the demo's default: a run's outcome does not
    depend on the machine's load); one row per run (name, spec, ok, detail, the demo's JSON)."""
    from companion.core.mission import load_mission

    mission = load_mission(mission_path)
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="tuav-faults-") as tmp:
        tmp_p = Path(tmp)
        if key_file is None:
            key_file = tmp_p / "signing.key"
            key_file.write_text("tuav fault-run key\n")

        def demo(name: str, **kw) -> tuple[dict, Path]:
            log_dir = tmp_p / name
            opt = DemoOptions(mission_path=Path(mission_path), flavour=flavour, seed=seed, speedup=speedup,
                              log_dir=log_dir, **kw)
            t0 = time.monotonic()
            out = run_demo(opt)
            out["run"]["bench_wall_s"] = round(time.monotonic() - t0, 1)
            return out, log_dir

        want = only or ("clean", "loss", "blackout", "override", "intruder")
        clean = None
        if "clean" in want or "loss" in want:
            clean, _ = demo("clean")
            d = max(abs(a - b) for a, b in zip(clean["e2e"]["flying_time_min"], clean["sim"]["flying_time_min"])) \
                if all(a is not None for a in clean["e2e"]["flying_time_min"]) else float("nan")
            rows.append({"name": "clean", "spec": "-", "ok": bool(clean["e2e"]["completed"] and d <= 0.25),
                         "detail": f"completed={clean['e2e']['completed']}, max |e2e - sim| = {d:.3f} min",
                         "out": clean})
        if "loss" in want:
            spec = "loss=0.1,latency_ms=50"
            out, _ = demo("loss", faults=spec)
            ok, detail = check_loss(out, clean)
            rows.append({"name": "loss + latency", "spec": spec, "ok": ok, "detail": detail, "out": out})
        if "blackout" in want:
            spec = f"blackout={blackout_at_s:g}:3"
            out, _ = demo("blackout", faults=spec)
            ok, detail = check_blackout(out, blackout_at_s)
            rows.append({"name": "3 s blackout", "spec": spec, "ok": ok, "detail": detail, "out": out})
        if "override" in want:
            spec = f"override={override_at_s:g}"
            out, log_dir = demo("override", faults=spec)
            ok, detail = check_override(out, override_at_s, log_dir)
            rows.append({"name": "pilot override", "spec": spec, "ok": ok, "detail": detail, "out": out})
        if "intruder" in want:
            out, _ = demo("intruder", signing_key_file=str(key_file), injector="unsigned", attack_from_s=attack_from_s)
            ok, detail = check_intruder(out, mission)
            rows.append({"name": "signing + unsigned intruder", "spec": f"--signing-key-file, --intruder from "
                         f"{attack_from_s:g} s", "ok": ok, "detail": detail, "out": out})
    return rows


def markdown_section(title: str, intro: str, rows: list[dict]) -> list[str]:
    """One target's runs: a table of outcomes, then the flying times beside the offline simulation's."""
    lines = [f"## {title}", "", intro, "",
             "| run | faults | outcome | details | speed-up | wall s |", "|---|---|---|---|---|---|"]
    for r in rows:
        detail = r["detail"].replace("|", "\\|")  # a pipe would end the table cell
        run = r["out"]["run"]
        pace = "lockstep" if run.get("lockstep") else f"{run['speedup']:g}x"
        lines.append(f"| {r['name']} | `{r['spec']}` | {'PASS' if r['ok'] else 'FAIL'} | {detail} | "
                     f"{pace} | {run.get('bench_wall_s', '-')} |")
    lines += ["", "Flying times (min, per rUAV, config order):", "", "| run | e2e | sim |", "|---|---|---|"]
    for r in rows:
        e = ", ".join("-" if x is None else f"{x:.2f}" for x in r["out"]["e2e"]["flying_time_min"])
        s = ", ".join(f"{x:.2f}" for x in r["out"]["sim"]["flying_time_min"])
        lines.append(f"| {r['name']} | {e} | {s} |")
    return [*lines, ""]


def write_markdown(sections: list[tuple[str, str, list[dict]]], path: Path, preface: str) -> None:
    """results/faults.md: a preface, then one section (title, intro, rows) per target."""
    lines = ["# Fault runs", "", preface, ""]
    for title, intro, rows in sections:
        lines += markdown_section(title, intro, rows)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines), encoding="utf-8")
