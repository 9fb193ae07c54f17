"""A flight's picture (``tuav plot-flight``): the charger's track over the grid, the rUAVs' batteries
and the harvest over time, the flight beside ``tuav simulate`` from the same initial conditions.

Two halves, so a fleet (several chargers, moving rUAVs) draws with the same code:

* :func:`flight_data` reads one charger's flight from its companion log directory into a
  :class:`FlightPicture`: the track from the .tlog's LOCAL_POSITION_NED (the autopilot's estimate),
  the batteries from the decisions' rUAV reports in the flight log, the harvest from those reports
  by the energy balance (B(t) = B0 + H(t) - Pc t, as the companion's summary computes it; a report
  carries the battery to 1/36 Wh, so each point is within 0.014 Wh per rUAV; the last, at the last
  rUAV's crossing of the reserve, is the emulator's total when ``tuav demo``'s emulator summary,
  with the exact initial batteries, is beside the log), and the model's batteries and harvest from
  ``simulate_episode`` (the reference model's step) from the same batteries, start cell and policy.
* :func:`draw` draws any :class:`FlightPicture`: chargers is a list of tracks, and each rUAV is a
  cell or a track.

Times are minutes since the episode start.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.core import grid
from companion.core.errors import UserError
from companion.core.mission import load_mission
from companion.flight_log import LOG_NAME, TLOG_NAME, tlog_messages

ROOT = Path(__file__).resolve().parents[2]
PICTURE_NAME = "flight.png"
EMULATOR_SUMMARY = "ruavs-summary.json"  # tuav demo's, beside the companion's directory


@dataclass
class Track:
    """A vehicle's horizontal path in the autopilot's local NED frame."""

    label: str
    t_min: np.ndarray  # since the episode start
    north_m: np.ndarray
    east_m: np.ndarray


@dataclass
class Series:
    t_min: np.ndarray
    values: np.ndarray


@dataclass
class FlightPicture:
    """What the picture draws; every series is plain data, so a test can check it before drawing."""

    title: str
    mission: object  # companion.core.mission.Mission: the grid, the reserve
    chargers: list[Track]
    ruavs: dict[str, int | Track]  # rUAV label -> its cell index, or its track when it moves
    batteries: dict[str, Series]  # the flight's, per rUAV label
    harvest: Series  # the flight's total, Wh
    model_batteries: dict[str, Series] = field(default_factory=dict)
    model_harvest: Series | None = None
    model_label: str = "tuav simulate"


# ---------------------------------------------------------------- reading a flight


def find_flight_dir(log_dir: Path) -> Path:
    """The companion's log directory: LOG_DIR itself or its ``companion/`` (what ``tuav demo`` writes)."""
    log_dir = Path(log_dir)
    if not log_dir.is_dir():
        raise UserError(f"{log_dir}: no such directory")
    for d in (log_dir, log_dir / "companion"):
        if (d / LOG_NAME).is_file():
            return d
    raise UserError(f"{log_dir / LOG_NAME}: missing (and no {Path('companion') / LOG_NAME} under {log_dir}): "
                    "expected a companion's flight log directory")


def read_flight_log(path: Path) -> list[dict]:
    out = []
    try:
        with open(path, encoding="utf-8") as f:
            for n, line in enumerate(f, 1):
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    raise UserError(f"{path}: line {n}: not a JSON object (a corrupt flight log)") from None
                if not isinstance(rec, dict):
                    raise UserError(f"{path}: line {n}: not a JSON object (a corrupt flight log)")
                out.append(rec)
    except (OSError, UnicodeDecodeError) as e:
        raise UserError(f"{path}: cannot read: {e}") from None
    return out


def tlog_local_positions(path: Path, sysid: int | None = None) -> np.ndarray:
    """float64 [n, 4]: (time_boot_ms / 1000, x, y, z) of every LOCAL_POSITION_NED in a .tlog from
    ``sysid`` (any if None)."""
    try:
        rows = [(m.time_boot_ms / 1000.0, m.x, m.y, m.z) for m in tlog_messages(path, "LOCAL_POSITION_NED")
                if sysid is None or m.get_srcSystem() == sysid]
    except OSError as e:  # pyserial's SerialException, from pymavlink's opening of the file, is one
        raise UserError(f"{path}: cannot read: {e}") from None
    return np.array(rows, dtype=np.float64).reshape(-1, 4)


def _exact_initial_batteries(log_dir: Path, sysids: list[int]) -> list[float] | None:
    """The initial batteries the rUAV emulator flew with (``tuav demo``'s summary beside the companion's
    directory), exactly; None without one. The flight log's come through BATTERY_STATUS, in 1/36 Wh."""
    for p in (log_dir / EMULATOR_SUMMARY, log_dir.parent / EMULATOR_SUMMARY):
        try:
            emu = json.loads(p.read_text(encoding="utf-8"))
            by_id = {int(r["system_id"]): float(r["initial_wh"]) for r in emu["ruavs"]}
            return [by_id[s] for s in sysids]
        except (OSError, ValueError, KeyError, TypeError):
            continue
    return None


def flight_data(log_dir, mission_path=None, policy_path=None) -> FlightPicture:
    """One charger's flight from its log directory, beside ``tuav simulate``.

    ``mission_path`` defaults to mission_configs/<the flight log's mission>.yaml and ``policy_path``
    to the policy the flight log names.
    """
    from sim.model.episode import simulate_episode

    fdir = find_flight_dir(Path(log_dir))
    log_path, tlog_path = fdir / LOG_NAME, fdir / TLOG_NAME
    recs = read_flight_log(log_path)
    start = next((r for r in recs if r.get("type") == "start"), None)
    ep = next((r for r in recs if r.get("type") == "event" and r.get("event") == "episode_start"), None)
    if start is None or not isinstance(start.get("mission"), str):
        raise UserError(f"{log_path}: no start record naming the mission")
    if ep is None or not isinstance(ep.get("t_vehicle_s"), (int, float)):
        raise UserError(f"{log_path}: no episode_start event: the episode never started")
    if not tlog_path.is_file():
        raise UserError(f"{tlog_path}: missing")
    mission_path = Path(mission_path) if mission_path else ROOT / "mission_configs" / f"{start['mission']}.yaml"
    if not mission_path.is_file():
        raise UserError(f"{log_path}: mission {start['mission']!r}: no {mission_path}; pass --mission")
    mission = load_mission(mission_path)
    if mission.name != start["mission"]:
        raise UserError(f"{mission_path}: mission {mission.name!r}, but {log_path} flew {start['mission']!r}")
    policy = Path(policy_path) if policy_path else Path(str(start.get("policy")))
    if not policy.is_file():
        raise UserError(f"{log_path}: policy {policy}: no such file; pass --policy")

    t0 = float(ep["t_vehicle_s"])
    sysids = list(mission.deployment.ruav_system_ids)
    labels = [f"rUAV {s}" for s in sysids]
    n = len(sysids)
    try:
        b0_log = [float(x) for x in ep["batteries_wh"]]
        start_cell = int(ep["start_cell"])
        if len(b0_log) != n:
            raise ValueError
    except (KeyError, TypeError, ValueError):
        raise UserError(f"{log_path}: episode_start: expected start_cell and {n} batteries_wh") from None
    b0 = _exact_initial_batteries(fdir, sysids) or b0_log
    autopilot = next((r.get("sysid") for r in recs if r.get("event") == "autopilot_found"), None)

    pos = tlog_local_positions(tlog_path, autopilot if isinstance(autopilot, int) else None)
    if len(pos) == 0:
        raise UserError(f"{tlog_path}: no LOCAL_POSITION_NED from the autopilot in it (not a .tlog, or a corrupt one): "
                        "no track to draw")
    track = Track("charger", (pos[:, 0] - t0) / 60.0, pos[:, 1], pos[:, 2])

    batteries, harvest = reported_series(recs, mission, b0, labels, log_path)
    sim = simulate_episode(mission, str(policy), b0, start_cell)
    model_batteries, model_harvest = model_series(sim, labels, mission)
    flavour = next((r.get("flavour") for r in recs if r.get("event") == "autopilot_found"), None) or "?"
    total = f"{harvest.values[-1]:.3f}" if len(harvest.values) else "-"
    title = (f"{mission.name} ({flavour}), batteries {', '.join(f'{b:.1f}' for b in b0)} Wh: "
             f"harvest {total} Wh, model {sim['harvested_wh_total']:.3f} Wh")
    ruavs = {labels[i]: int(c) for i, c in enumerate(mission.ruav_cell_indices)}
    return FlightPicture(title=title, mission=mission, chargers=[track], ruavs=ruavs, batteries=batteries,
                         harvest=harvest, model_batteries=model_batteries, model_harvest=model_harvest,
                         model_label=f"tuav simulate ({mission_path.name})")


def reported_series(recs: list[dict], mission, b0: list[float], labels: list[str], log_path: Path
                    ) -> tuple[dict[str, Series], Series]:
    """The batteries (per label) and the total harvest the rUAVs reported: each decision's reports
    (those for t0 + k T), then each rUAV's crossing of the reserve at its LEFT_S flying time."""
    sysids = list(mission.deployment.ruav_system_ids)
    n = len(sysids)
    left_s: dict[int, float] = {}
    for r in recs:
        if r.get("type") == "ruav_left_time" and isinstance(r.get("left_s"), (int, float)):
            left_s[int(r["sysid"])] = float(r["left_s"])
    pc, reserve, step_s = mission.battery.consumption_w, mission.battery.reserve_wh, mission.step_s
    bat_t: list[list[float]] = [[] for _ in range(n)]
    bat_v: list[list[float]] = [[] for _ in range(n)]
    h_t: list[float] = []
    h_v: list[float] = []
    held = [0.0] * n  # each rUAV's harvest so far (kept once it has left)

    def left_harvest(i: int) -> float:  # at the crossing: B = reserve
        return reserve - b0[i] + pc * left_s[sysids[i]] / 3600.0

    for r in recs:
        if r.get("type") != "decision":
            continue
        try:
            t = int(r["k"]) * step_s  # the reports it read are those for t0 + k T
            bats, live = list(r["batteries_wh"]), list(r["live"])
            if len(bats) != n or len(live) != n:
                raise ValueError
        except (KeyError, TypeError, ValueError):
            raise UserError(f"{log_path}: decision {r.get('k')!r}: expected k, batteries_wh and live "
                            f"for {n} rUAVs") from None
        for i in range(n):
            if live[i] and isinstance(bats[i], (int, float)):
                bat_t[i].append(t)
                bat_v[i].append(float(bats[i]))
                # at t = 0 the harvest is 0 by definition (a report carries the battery to 1/36 Wh)
                held[i] = float(bats[i]) - b0[i] + pc * t / 3600.0 if t > 0.0 else 0.0
            elif sysids[i] in left_s:
                held[i] = left_harvest(i)
        h_t.append(t)
        h_v.append(sum(held))
    for i, s in enumerate(sysids):
        if s in left_s:
            bat_t[i].append(left_s[s])
            bat_v[i].append(reserve)
    if len(left_s) == n and n:  # every rUAV left: the total at the last crossing, exactly
        h_t.append(max(left_s.values()))
        h_v.append(sum(left_harvest(i) for i in range(n)))
    batteries = {labels[i]: Series(np.array(bat_t[i]) / 60.0, np.array(bat_v[i])) for i in range(n)}
    return batteries, Series(np.array(h_t) / 60.0, np.array(h_v))


def model_series(sim: dict, labels: list[str], mission) -> tuple[dict[str, Series], Series]:
    """Batteries (per label) and the total harvest over time from a ``simulate_episode`` result."""
    reserve_wh, step_s = mission.battery.reserve_wh, mission.step_s
    ft_s = [60.0 * x for x in sim["flying_time_min"]]
    bt = [[0.0] for _ in labels]
    bv = [[float(b)] for b in sim["battery_wh"]]
    ht, hv, total = [0.0], [0.0], 0.0
    for st in sim["steps"]:
        t_end = st["t_s"] + step_s
        for i in range(len(labels)):
            if bt[i][-1] >= ft_s[i]:
                continue  # already left
            if t_end >= ft_s[i]:
                bt[i].append(ft_s[i])
                bv[i].append(reserve_wh)
            else:
                bt[i].append(t_end)
                bv[i].append(st["battery_wh"][i])
        total += sum(st["harvested_wh"])
        ht.append(min(t_end, max(ft_s)))
        hv.append(total)
    batteries = {lab: Series(np.array(bt[i]) / 60.0, np.array(bv[i])) for i, lab in enumerate(labels)}
    return batteries, Series(np.array(ht) / 60.0, np.array(hv))


# ---------------------------------------------------------------- drawing


def dwell_fraction(mission, tracks: list[Track], end_min: float = np.inf) -> np.ndarray:
    """[n_cells]: the share of the chargers' episode time (0 to ``end_min``) spent over each cell (its
    square, clamped onto the grid), weighted by the time between position samples."""
    g, origin = mission.grid, mission.deployment.origin_ned_m
    out = np.zeros(g.rows * g.cols)
    for tr in tracks:
        t = np.asarray(tr.t_min, dtype=np.float64)
        if len(t) < 2:
            continue
        w = np.diff(t)
        r = np.clip(np.floor((tr.north_m[:-1] - origin[0]) / g.cell_size_m), 0, g.rows - 1).astype(int)
        c = np.clip(np.floor((tr.east_m[:-1] - origin[1]) / g.cell_size_m), 0, g.cols - 1).astype(int)
        keep = (t[:-1] >= 0.0) & (t[:-1] < end_min) & (w > 0.0)
        out += np.bincount(r[keep] * g.cols + c[keep], weights=w[keep], minlength=out.size)
    total = out.sum()
    return out / total if total > 0 else out


def draw(pic: FlightPicture, out_png) -> Path:
    """Three panels (track over the grid, batteries, harvest) into ``out_png``."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt
    from matplotlib.collections import LineCollection

    m = pic.mission
    g, origin = m.grid, m.deployment.origin_ned_m
    fig = plt.figure(figsize=(13, 4.8), dpi=110)
    gs = fig.add_gridspec(1, 3, width_ratios=[1.0, 1.25, 1.25])
    ax_g, ax_b, ax_h = fig.add_subplot(gs[0]), fig.add_subplot(gs[1]), fig.add_subplot(gs[2])
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]

    # the grid: east to the right, north up
    for r in range(g.rows + 1):
        ax_g.plot([origin[1], origin[1] + g.cols * g.cell_size_m], [origin[0] + r * g.cell_size_m] * 2,
                  color="0.8", lw=0.8, zorder=0)
    for c in range(g.cols + 1):
        ax_g.plot([origin[1] + c * g.cell_size_m] * 2, [origin[0], origin[0] + g.rows * g.cell_size_m],
                  color="0.8", lw=0.8, zorder=0)
    dwell = dwell_fraction(m, pic.chargers, float(pic.harvest.t_min[-1]) if len(pic.harvest.t_min) else np.inf)
    for cell, frac in enumerate(dwell):
        if frac > 0.0:
            r, c = grid.cell_rowcol(cell, g.cols)
            x0, y0 = origin[1] + c * g.cell_size_m, origin[0] + r * g.cell_size_m
            ax_g.add_patch(plt.Rectangle((x0, y0), g.cell_size_m, g.cell_size_m, color="tab:blue",
                                         alpha=0.05 + 0.3 * frac, lw=0, zorder=0))
            ax_g.annotate(f"{100 * frac:.0f} %", (x0 + 0.05 * g.cell_size_m, y0 + 0.95 * g.cell_size_m),
                          va="top", fontsize=7, color="0.3")
    ruav_colour = {lab: colours[(k + 1) % len(colours)] for k, lab in enumerate(pic.ruavs)}
    for lab, where in pic.ruavs.items():
        if isinstance(where, Track):
            ax_g.plot(where.east_m, where.north_m, color=ruav_colour[lab], lw=1.0, alpha=0.8)
            e, nth = where.east_m[-1], where.north_m[-1]
        else:
            nth, e, _ = grid.cell_setpoint_ned(m, where)
        ax_g.scatter([e], [nth], marker="s", s=160, color=ruav_colour[lab], alpha=0.35, zorder=1)
        ax_g.annotate(lab, (e, nth), textcoords="offset points", xytext=(0, -16), ha="center", fontsize=8)
    cmap = plt.get_cmap("viridis")
    t_max = max((float(np.nanmax(tr.t_min)) for tr in pic.chargers if len(tr.t_min)), default=1.0) or 1.0
    for k, tr in enumerate(pic.chargers):
        pts = np.column_stack([tr.east_m, tr.north_m])
        if len(pts) < 2:
            continue
        segs = np.stack([pts[:-1], pts[1:]], axis=1)
        lc = LineCollection(segs, cmap=cmap, norm=plt.Normalize(0.0, t_max), lw=1.4, zorder=2)
        lc.set_array(np.clip(tr.t_min[:-1], 0.0, None))
        ax_g.add_collection(lc)
        ax_g.plot(pts[0, 0], pts[0, 1], "o", ms=5, color="k", zorder=3)
        ax_g.annotate(tr.label if len(pic.chargers) > 1 else "takeoff", pts[0], textcoords="offset points",
                      xytext=(6, 4), fontsize=8)
        if k == 0:
            fig.colorbar(lc, ax=ax_g, fraction=0.046, pad=0.04, label="episode time (min)")
    pad = 0.25 * g.cell_size_m
    ax_g.set_xlim(origin[1] - pad, origin[1] + g.cols * g.cell_size_m + pad)
    ax_g.set_ylim(origin[0] - pad, origin[0] + g.rows * g.cell_size_m + pad)
    ax_g.set_aspect("equal")
    ax_g.set_xlabel("east (m)")
    ax_g.set_ylabel("north (m)")
    ax_g.set_title("charger track (autopilot's estimate)" if len(pic.chargers) == 1 else "charger tracks")

    for lab, s in pic.batteries.items():
        ax_b.plot(s.t_min, s.values, color=ruav_colour.get(lab), lw=2.0, alpha=0.8, label=lab)
    for k, (lab, s) in enumerate(pic.model_batteries.items()):
        ax_b.plot(s.t_min, s.values, color="k", lw=0.8, ls="--", label=pic.model_label if k == 0 else None)
    ax_b.axhline(m.battery.reserve_wh, color="0.5", lw=0.8, ls=":", label="reserve")
    ax_b.set_xlabel("episode time (min)")
    ax_b.set_ylabel("battery (Wh)")
    ax_b.set_title("rUAV batteries (flight, model dashed)")
    ax_b.legend(fontsize=7)

    # markers: each point is one decision's reports, which carry a battery to 1/36 Wh
    ax_h.plot(pic.harvest.t_min, pic.harvest.values, color="tab:blue", lw=1.2, alpha=0.8, marker="o",
              ms=2.5 if len(pic.harvest.t_min) < 100 else 1.0, label="flight (the rUAVs' reports, to 1/36 Wh)")
    if pic.model_harvest is not None:
        ax_h.plot(pic.model_harvest.t_min, pic.model_harvest.values, color="k", lw=0.8, ls="--",
                  label=pic.model_label)
    ax_h.set_xlabel("episode time (min)")
    ax_h.set_ylabel("harvested, all rUAVs (Wh)")
    ax_h.set_title("harvest")
    ax_h.legend(fontsize=8, loc="upper left")
    for ax in (ax_b, ax_h):
        ax.grid(alpha=0.3)
        ax.set_xlim(left=0.0)

    fig.suptitle(pic.title, fontsize=10)
    fig.tight_layout()
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        fig.savefig(out)
    except OSError as e:
        raise UserError(f"{out}: cannot write: {e}") from None
    finally:
        plt.close(fig)
    return out


def plot_flight(log_dir, out_png=None, mission_path=None, policy_path=None) -> Path:
    """Read one flight and draw it; the picture goes to ``out_png`` (default LOG_DIR/flight.png)."""
    pic = flight_data(log_dir, mission_path, policy_path)
    return draw(pic, Path(out_png) if out_png else Path(log_dir) / PICTURE_NAME)
