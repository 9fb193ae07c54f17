"""The charger's hover error and hops measured from companion flight logs (``tuav hover-error LOG ...``).

A companion log directory holds ``flight_log.jsonl`` (each decision's vehicle time and position
setpoint, the episode start, the rUAVs leaving) and ``flight.tlog`` (every MAVLink frame, among
them the autopilot's LOCAL_POSITION_NED). The offsets are position minus setpoint, during the
episode (from its first decision until the last rUAV left), at hover: once the setpoint has not
changed for ``settle_s`` (15) vehicle seconds, so a hop between cells is not counted as hover error
(ArduCopter's approach to a new setpoint takes ~10 s to settle to its 0.02 m: those seconds belong
to the hop, the ``transit`` block below).
Their figures make a mission's ``hover_error`` block (docs/model.md, "Hover error").

The hops make its ``transit`` block (docs/model.md, "Transit"): for every step that starts with a
move from cell a to cell b, the power-weighted seconds the charger spends over a and over b, as
seen by receivers h under the two setpoints (``h^2 / max(h^2, d^2)``, the Friis shape relative to
the overhead power): ``kept_s`` is the one over a, ``lost_s`` the step's length minus the one over
b (divided by the hover error's overhead factor, which the model applies on its own).
"""

from __future__ import annotations

import bisect
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.core.errors import UserError
from companion.flight_log import LOG_NAME, TLOG_NAME, tlog_messages

AUTOPILOT_SYSID = 1
DEFAULT_SETTLE_S = 15.0


@dataclass(frozen=True)
class HoverOffsets:
    """Offsets (m) of every hover sample: north, east, up (up: the charger above its setpoint)."""

    north: np.ndarray
    east: np.ndarray
    up: np.ndarray
    episode_s: float  # vehicle seconds of episode in the logs
    hover_s: float  # of which at hover (setpoint unchanged for settle_s)
    logs: tuple[str, ...]

    @property
    def horizontal(self) -> np.ndarray:
        return np.hypot(self.north, self.east)


def _read_flight_log(path: Path) -> list[dict]:
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as e:
        raise UserError(f"{path}: cannot read the companion's flight log: {e}") from None
    out = []
    for n, line in enumerate(lines, 1):
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            raise UserError(f"{path}: line {n}: not JSON (expected one object a line)") from None
        if isinstance(rec, dict):
            out.append(rec)
    return out


def _setpoints(log_dir: Path) -> tuple[list[float], list[tuple[float, float, float]], float, float]:
    """Decision times and setpoints, and the episode's [start, end] in vehicle seconds."""
    recs = _read_flight_log(log_dir / LOG_NAME)
    times, setpoints = [], []
    for rec in recs:
        sp = rec.get("setpoint_ned")
        if rec.get("type") == "decision" and isinstance(sp, list) and len(sp) == 3:
            times.append(float(rec["t_vehicle_s"]))
            setpoints.append(tuple(float(x) for x in sp))
    if not times:
        raise UserError(f"{log_dir / LOG_NAME}: no decisions with a setpoint: not a flown episode")
    left = [float(r["t_vehicle_s"]) for r in recs if r.get("type") == "event" and r.get("event") == "ruav_left"
            and isinstance(r.get("t_vehicle_s"), (int, float))]
    end = max(left) if left else times[-1]
    return times, setpoints, times[0], end


def _positions(tlog: Path) -> list[tuple[float, float, float, float]]:
    """(vehicle s, north, east, down) of every LOCAL_POSITION_NED the autopilot sent."""
    if not tlog.exists():
        raise UserError(f"{tlog}: no such file (the companion writes it beside {LOG_NAME})")
    return [(m.time_boot_ms / 1000.0, float(m.x), float(m.y), float(m.z))
            for m in tlog_messages(tlog, "LOCAL_POSITION_NED") if m.get_srcSystem() == AUTOPILOT_SYSID]


def measure(log_dirs: list[str | Path], settle_s: float = DEFAULT_SETTLE_S) -> HoverOffsets:
    """Hover offsets pooled over the given companion log directories."""
    if not settle_s >= 0:
        raise UserError(f"--settle-s: expected a number >= 0, got {settle_s}")
    north, east, up = [], [], []
    episode_s = hover_s = 0.0
    for d in map(Path, log_dirs):
        if not d.is_dir():
            raise UserError(f"{d}: not a directory (expected a companion log directory with {LOG_NAME})")
        times, setpoints, t_start, t_end = _setpoints(d)
        # when each decision's setpoint was first commanded (a hover decision keeps the time of the move)
        since = []
        for k, sp in enumerate(setpoints):
            since.append(since[-1] if k and sp == setpoints[k - 1] else times[k])
        pos = [p for p in _positions(d / TLOG_NAME) if t_start <= p[0] <= t_end]
        episode_s += t_end - t_start
        prev_t = None
        for t, n, e, z in pos:
            k = bisect.bisect_right(times, t) - 1
            if t - since[k] < settle_s:
                prev_t = None
                continue
            sn, se, sz = setpoints[k]
            north.append(n - sn)
            east.append(e - se)
            up.append(sz - z)  # NED: down is positive
            if prev_t is not None:
                hover_s += t - prev_t
            prev_t = t
    if len(north) < 2:
        raise UserError(f"{', '.join(map(str, log_dirs))}: fewer than 2 hover samples (LOCAL_POSITION_NED "
                        f"with the setpoint unchanged for {settle_s:g} s) during the episode")
    return HoverOffsets(np.array(north), np.array(east), np.array(up), episode_s, hover_s,
                        tuple(str(d) for d in log_dirs))


@dataclass(frozen=True)
class Hops:
    """Per hop kind (orthogonal, diagonal): the lost and kept seconds of every measured hop."""

    lost_s: dict[str, list[float]]
    kept_s: dict[str, list[float]]


def measure_hops(log_dirs: list[str | Path], mission, overhead: float = 1.0) -> Hops:
    """The hops of full-length steps in the given logs (see the module's docstring)."""
    h = mission.radio.separation_m
    lost: dict[str, list[float]] = {"orthogonal": [], "diagonal": []}
    kept: dict[str, list[float]] = {"orthogonal": [], "diagonal": []}
    for d in map(Path, log_dirs):
        times, setpoints, _t_start, t_end = _setpoints(d)
        pos = np.array(_positions(d / TLOG_NAME))
        if pos.size == 0:
            continue
        for k in range(1, len(times)):
            a, b = setpoints[k - 1], setpoints[k]
            if a == b:
                continue
            t0, t1 = times[k], times[k + 1] if k + 1 < len(times) else t_end
            if t1 - t0 < 0.9 * mission.step_s:
                continue  # the episode ended within the step
            sel = pos[(pos[:, 0] >= t0) & (pos[:, 0] <= t1)]
            if len(sel) < 10:
                continue
            dn, de = abs(b[0] - a[0]), abs(b[1] - a[1])
            kind = "diagonal" if min(dn, de) > 0.5 * mission.grid.cell_size_m else "orthogonal"

            def over(sp, sel=sel):
                d2 = (sel[:, 1] - sp[0]) ** 2 + (sel[:, 2] - sp[1]) ** 2 + (sel[:, 3] - (sp[2] + h)) ** 2
                return float(np.trapezoid(h**2 / np.maximum(d2, h**2), sel[:, 0]))

            kept[kind].append(over(a))
            lost[kind].append((t1 - t0) - over(b) / overhead)
    return Hops(lost, kept)


def transit_figures(hops: Hops) -> dict[str, float]:
    """The mission's ``transit`` keys; a kind with no hop measured takes the other kind's figures."""
    out = {}
    for kind, other in (("orthogonal", "diagonal"), ("diagonal", "orthogonal")):
        src = kind if hops.lost_s[kind] else other
        if not hops.lost_s[src]:
            raise UserError("no hop between cells in a full-length step of these logs: nothing to measure "
                            "the transit from")
        lost = max(0.0, float(np.mean(hops.lost_s[src])))
        out[f"{kind}_lost_s"] = lost
        out[f"{kind}_kept_s"] = min(lost, max(0.0, float(np.mean(hops.kept_s[src]))))
    return out


def format_transit_block(hops: Hops, label: str) -> str:
    f = transit_figures(hops)
    counts = ", ".join(f"{len(hops.lost_s[k])} {k}" for k in ("orthogonal", "diagonal"))
    lines = [f"# hops measured: {counts} (a kind with none takes the other's figures)", "transit:"]
    lines += [f"  {k}: {v:.2f}" for k, v in f.items()]
    lines.append(f"  measured_on: {json.dumps(label)}")
    return "\n".join(lines) + "\n"


def hover_error_figures(off: HoverOffsets) -> dict[str, float]:
    """The mission's ``hover_error`` keys (docs/model.md): horizontal RMS, vertical mean and sd."""
    return {
        "horizontal_rms_m": float(math.sqrt(np.mean(off.north**2 + off.east**2))),
        "vertical_mean_m": float(np.mean(off.up)),
        "vertical_sd_m": float(np.std(off.up)),
    }


def format_block(off: HoverOffsets, label: str) -> str:
    """A ``hover_error:`` YAML block for a mission, with the figures behind it as comments."""
    f = hover_error_figures(off)
    hz = off.horizontal
    lines = [
        f"# {len(hz)} hover samples, {off.hover_s:.0f} s of {off.episode_s:.0f} s of episode, from {len(off.logs)} "
        f"flight log(s)",
        f"# horizontal offset: median {np.median(hz):.3f} m, p95 {np.percentile(hz, 95):.3f} m; vertical |offset|: "
        f"median {np.median(np.abs(off.up)):.3f} m, p95 {np.percentile(np.abs(off.up), 95):.3f} m",
        "hover_error:",
        f"  horizontal_rms_m: {f['horizontal_rms_m']:.3f}",
        f"  vertical_mean_m: {f['vertical_mean_m']:.3f}",
        f"  vertical_sd_m: {f['vertical_sd_m']:.3f}",
        f"  measured_on: {json.dumps(label)}",
    ]
    return "\n".join(lines) + "\n"
