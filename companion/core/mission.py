"""Mission config: the one loader and validator, and the mission fingerprint.

A mission YAML holds the paper's Table I, the model's decisions (docs/model.md), the Q-learning
protocol, the rUAV cells and the deployment/failsafe settings. Every error names the file and the
dotted key and says what was expected; it is raised as ``UserError`` (exit code 2 at the CLI).
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from companion.core import grid
from companion.core.errors import UserError

# ---------------------------------------------------------------- typed view of a mission


@dataclass(frozen=True)
class Grid:
    rows: int
    cols: int
    cell_size_m: float

    @property
    def n_cells(self) -> int:
        return self.rows * self.cols


@dataclass(frozen=True)
class Radio:
    pt_w: float
    gt_dbi: float
    gr_dbi: float
    freq_hz: float
    efficiency: float
    separation_m: float  # (D) charger altitude above the rUAVs


@dataclass(frozen=True)
class Battery:
    capacity_wh: float
    consumption_w: float
    reserve_wh: float
    init_range_wh: tuple[float, float]
    levels: int


@dataclass(frozen=True)
class Reward:
    mu: float
    nu: float


@dataclass(frozen=True)
class QLearning:
    """The paper's protocol: eps_k = max(0, 1 - k/eps_zero_episode), constant alpha."""

    episodes: int
    eps_zero_episode: int
    alpha: float
    gamma: float


ALT_REFS = ("home",)


@dataclass(frozen=True)
class GeoOrigin:
    """The grid placed on the map (``deployment.origin``): its south-west corner, the heading its
    rows grow along (degrees clockwise from true north; columns grow 90 degrees clockwise of it) and
    the rUAVs' altitude ``alt_m``.

    ``alt_ref`` is ``home``: ``alt_m`` is metres above the take-off point, never AMSL. The rUAVs and
    the charger each hold altitude on their own barometer relative to where they took off, the
    mission's altitude band and both autopilots' fence ceilings (ArduPilot FENCE_ALT_MAX, PX4
    GF_MAX_VER_DIST) are relative to home, and the local NED z the companion flies is relative to the
    EKF origin on the ground. An AMSL figure would have to be turned into that frame through a GPS
    altitude, metres off, against a charger-to-rUAV separation of about one metre."""

    lat: float
    lon: float
    heading_deg: float = 0.0
    alt_m: float = 10.0
    alt_ref: str = "home"


@dataclass(frozen=True)
class Deployment:
    ruav_system_ids: tuple[int, ...]
    # grid's south-west corner in the autopilot's local NED; None for a geographic mission until the
    # EKF origin places it (companion.core.grid.localise)
    origin_ned_m: tuple[float, float] | None
    ruav_altitude_m: float
    max_speed_m_s: float
    max_accel_m_s2: float
    start_cell: tuple[int, int] | None  # None: the cell nearest the charger after takeoff
    on_end: str  # "land" | "hold"
    origin: GeoOrigin | None = None  # the geographic form of the grid's placement


@dataclass(frozen=True)
class Failsafe:
    heartbeat_timeout_s: float
    resume_after_link_loss: bool
    link_stable_s: float
    ruav_telemetry_timeout_s: float
    geofence_margin_m: float
    altitude_min_m: float
    altitude_max_m: float
    command_retries: int
    command_timeout_s: float


@dataclass(frozen=True)
class HoverError:
    """(D) The charger's measured hover error about its cell setpoint (docs/model.md, "Hover error").

    Offsets: horizontal isotropic normal with ``E[dn^2 + de^2] = horizontal_rms_m^2``, vertical
    (up, charger above its setpoint) normal with this mean and standard deviation. Only the offline
    model uses it (the expected power); the companion flies the setpoints as ever.
    """

    horizontal_rms_m: float
    vertical_sd_m: float
    vertical_mean_m: float = 0.0
    measured_on: str = ""  # where the figures come from (free text, e.g. the tool's log list)


@dataclass(frozen=True)
class Transit:
    """(D) The charger's measured hop between cells (docs/model.md, "Transit").

    A step that starts with a move from cell a to cell b: each rUAV harvests b's power for
    ``step_s - lost_s`` and a's for ``kept_s`` seconds (power-weighted times of the real hop), per hop
    kind: orthogonal (one cell side) or diagonal.
    """

    orthogonal_lost_s: float
    orthogonal_kept_s: float
    diagonal_lost_s: float
    diagonal_kept_s: float
    measured_on: str = ""


FENCE_ACTIONS = ("rtl", "land", "report")
FENCE_AFTER_FLIGHT = ("restore", "remove", "keep")


@dataclass(frozen=True)
class Fence:
    """The autopilot's own geofence, uploaded before arming (companion.fence_upload): the grid plus
    ``failsafe.geofence_margin_m`` as an inclusion polygon, ``failsafe.altitude_max_m`` above home as
    its ceiling. ``action`` on a breach: rtl, land or report (a warning only). ``after_flight``:
    restore the autopilot's fence as it was, remove the polygon (parameters as they were), or keep
    the mission's fence."""

    action: str = "rtl"
    after_flight: str = "restore"


MOBILITY_KINDS = ("static", "path", "random_walk")


@dataclass(frozen=True)
class Mobility:
    """How an rUAV moves (docs/model.md, "Fleets"); ``static`` is the paper's."""

    kind: str = "static"  # static | path | random_walk
    path: tuple[tuple[int, int], ...] = ()  # path: cyclic cells, the first is the rUAV's start cell
    every: int = 1  # path: one cell onwards every ``every`` steps
    p: float = 0.0  # random_walk: probability of a move each step


@dataclass(frozen=True)
class Chargers:
    """The fleet of chargers (tUAVs); the paper's is one charger, start cell drawn each episode."""

    count: int = 1
    start_cells: tuple[tuple[int, int], ...] | None = None  # None: distinct uniform cells each episode
    static_cells: tuple[tuple[int, int], ...] | None = None  # the `static` baseline's cells (K > 1)
    tour_dwell: int = 5  # the `tour` baseline: steps hovering over each rUAV of the group
    # (D) an offline what-if: charger k drops out (stops powering, stays airborne) from step dropout_steps[k]
    dropout_steps: tuple[int | None, ...] | None = None

    @property
    def is_default(self) -> bool:
        return self == Chargers()


@dataclass(frozen=True)
class Mission:
    name: str
    grid: Grid
    ruav_cells: tuple[tuple[int, int], ...]
    radio: Radio
    battery: Battery
    step_s: float
    reward: Reward
    qlearning: QLearning
    deployment: Deployment
    failsafe: Failsafe
    source: str = "<memory>"
    chargers: Chargers = Chargers()
    ruav_mobility: tuple[Mobility, ...] = ()  # one per rUAV; empty: all static
    hover_error: HoverError | None = None  # None: the charger hovers exactly at its setpoint
    transit: Transit | None = None  # None: the charger moves between cells at once
    fence: Fence | None = None  # None: no autopilot fence (the companion's setpoint clamp only)

    @property
    def n_ruavs(self) -> int:
        return len(self.ruav_cells)

    @property
    def n_chargers(self) -> int:
        return self.chargers.count

    def mobility(self, i: int) -> Mobility:
        return self.ruav_mobility[i] if self.ruav_mobility else Mobility()

    @property
    def ruavs_static(self) -> bool:
        return all(self.mobility(i).kind == "static" for i in range(self.n_ruavs))

    @property
    def is_paper_shaped(self) -> bool:
        """One charger and static rUAVs: today's model, engine and policy format, to the last digit."""
        return self.chargers.count == 1 and self.ruavs_static

    @property
    def ruav_cell_indices(self) -> tuple[int, ...]:
        return tuple(grid.cell_index(r, c, self.grid.cols) for r, c in self.ruav_cells)

    @property
    def n_states(self) -> int:
        return grid.n_states(self.grid.n_cells, self.n_ruavs, self.battery.levels)

    @property
    def table_shape(self) -> tuple[int, int]:
        """A (joint) Q-table's shape: joint charger cells x levels, 9^K joint moves; (n_states, 9) for one charger."""
        k = self.chargers.count
        return self.grid.n_cells**k * self.battery.levels**self.n_ruavs, 9**k

    def fingerprint(self) -> dict[str, Any]:
        """What a policy depends on: a policy trained for another fingerprint is refused."""
        fp = {
            "grid": [self.grid.rows, self.grid.cols],
            "cell_size_m": self.grid.cell_size_m,
            "ruav_cells": [list(c) for c in self.ruav_cells],
            "levels": self.battery.levels,
            "capacity_wh": self.battery.capacity_wh,
            "reserve_wh": self.battery.reserve_wh,
            "step_s": self.step_s,
        }
        # Fleet keys only where they differ from the paper's: a one-charger static mission keeps
        # today's fingerprint, so the shipped policies still load.
        if self.chargers.count != 1:
            fp["chargers"] = self.chargers.count
        if self.chargers.dropout_steps is not None:
            fp["dropout_steps"] = list(self.chargers.dropout_steps)
        if not self.ruavs_static:
            fp["mobility"] = [_lists(dataclasses.asdict(self.mobility(i))) for i in range(self.n_ruavs)]
        return fp

    def replace(self, section: str | None = None, **changes) -> Mission:
        """A copy with fields changed (``section`` names a sub-dataclass), validated again."""
        if section is None:
            new = dataclasses.replace(self, **changes)
        else:
            new = dataclasses.replace(self, **{section: dataclasses.replace(getattr(self, section), **changes)})
        check_model(new, new.source)
        return new

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form, as in the YAML (used to keep a run's full config beside its results)."""
        d = dataclasses.asdict(self)
        d.pop("source")
        d.pop("ruav_mobility")
        dep = d["deployment"]
        if dep["origin"] is None:  # a local mission keeps its config as it was
            dep.pop("origin")
        else:  # the geographic form: its own altitude, no local corner
            dep.pop("origin_ned_m")
            dep.pop("ruav_altitude_m")
        for key in ABSENT_IS_NONE:  # a mission without them keeps its config as it was
            if d[key] is None:
                d.pop(key)
        chargers = d.pop("chargers")
        d["ruavs"] = [{"cell": list(c)} for c in d.pop("ruav_cells")]
        for i, item in enumerate(d["ruavs"]):
            mob = self.mobility(i)
            if mob.kind == "path":
                item.update(mobility="path", path=[list(c) for c in mob.path], every=mob.every)
            elif mob.kind == "random_walk":
                item.update(mobility="random_walk", p=mob.p)
        if not self.chargers.is_default:  # a one-charger mission's config stays as it was
            d["chargers"] = {k: v for k, v in chargers.items() if v is not None}
        return _lists(d)


def _lists(x):
    if isinstance(x, dict):
        return {k: _lists(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_lists(v) for v in x]
    return x


# ---------------------------------------------------------------- schema

_REQUIRED = object()


@dataclass(frozen=True)
class Field:
    kind: str  # int, float, bool, str, pair_float, pair_int, int_list, choice
    default: Any = _REQUIRED
    positive: bool = False
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] = ()
    nullable: bool = False


SCHEMA: dict[str, dict[str, Field]] = {
    "grid": {
        "rows": Field("int", positive=True),
        "cols": Field("int", positive=True),
        "cell_size_m": Field("float", positive=True),
    },
    "radio": {
        "pt_w": Field("float", positive=True),
        "gt_dbi": Field("float"),
        "gr_dbi": Field("float"),
        "freq_hz": Field("float", positive=True),
        "efficiency": Field("float", positive=True, hi=1.0),
        "separation_m": Field("float", positive=True),
    },
    "battery": {
        "capacity_wh": Field("float", positive=True),
        "consumption_w": Field("float", positive=True),
        "reserve_wh": Field("float", positive=True),
        "init_range_wh": Field("pair_float"),
        "levels": Field("int", lo=2),
    },
    "reward": {"mu": Field("float"), "nu": Field("float")},
    "qlearning": {
        "episodes": Field("int", positive=True),
        "eps_zero_episode": Field("int", positive=True),
        "alpha": Field("float", positive=True, hi=1.0),
        "gamma": Field("float", lo=0.0, hi=1.0),
    },
    "deployment": {
        "ruav_system_ids": Field("int_list"),
        "origin_ned_m": Field("pair_float", default=(0.0, 0.0)),
        "ruav_altitude_m": Field("float", positive=True, default=10.0),
        "max_speed_m_s": Field("float", positive=True, default=8.0),
        "max_accel_m_s2": Field("float", positive=True, default=4.0),
        "start_cell": Field("pair_int", nullable=True, default=None),
        "on_end": Field("choice", choices=("land", "hold"), default="land"),
        "origin": Field("geo_origin", nullable=True, default=None),
    },
    "failsafe": {
        "heartbeat_timeout_s": Field("float", positive=True, default=1.5),
        "resume_after_link_loss": Field("bool", default=True),
        "link_stable_s": Field("float", lo=0.0, default=2.0),
        "ruav_telemetry_timeout_s": Field("float", positive=True, default=5.0),
        "geofence_margin_m": Field("float", lo=0.0, default=2.0),
        "altitude_min_m": Field("float", lo=0.0, default=2.0),
        "altitude_max_m": Field("float", positive=True, default=50.0),
        "command_retries": Field("int", lo=0, default=3),
        "command_timeout_s": Field("float", positive=True, default=1.0),
    },
}
SCHEMA["chargers"] = {
    "count": Field("int", positive=True, default=1),
    "start_cells": Field("cell_list", nullable=True, default=None),
    "static_cells": Field("cell_list", nullable=True, default=None),
    "tour_dwell": Field("int", positive=True, default=5),
    "dropout_steps": Field("opt_int_list", nullable=True, default=None),
}
SCHEMA["hover_error"] = {
    "horizontal_rms_m": Field("float", lo=0.0),
    "vertical_sd_m": Field("float", lo=0.0),
    "vertical_mean_m": Field("float", default=0.0),
    "measured_on": Field("str", default=""),
}
SCHEMA["transit"] = {
    "orthogonal_lost_s": Field("float", lo=0.0),
    "orthogonal_kept_s": Field("float", lo=0.0),
    "diagonal_lost_s": Field("float", lo=0.0),
    "diagonal_kept_s": Field("float", lo=0.0),
    "measured_on": Field("str", default=""),
}
SCHEMA["fence"] = {
    "action": Field("choice", choices=FENCE_ACTIONS, default="rtl"),
    "after_flight": Field("choice", choices=FENCE_AFTER_FLIGHT, default="restore"),
}
TOP_LEVEL = ("name", "grid", "ruavs", "radio", "battery", "step_s", "reward", "qlearning", "deployment", "failsafe",
             "chargers", "hover_error", "transit", "fence")
OPTIONAL_SECTIONS = ("deployment", "failsafe", "chargers")  # every key in them has a default
ABSENT_IS_NONE = ("hover_error", "transit", "fence")  # optional sections whose absence means "none", not the defaults
RUAV_KEYS = ("cell", "mobility", "path", "every", "p")


def _err(src: str, key: str, msg: str) -> UserError:
    return UserError(f"{src}: {key}: {msg}")


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_value(src: str, key: str, f: Field, v):
    if v is None:
        if f.nullable:
            return None
        raise _err(src, key, f"expected {f.kind.replace('_', ' ')}, got null")
    if f.kind == "int":
        if not isinstance(v, int) or isinstance(v, bool):
            raise _err(src, key, f"expected an integer, got {v!r}")
    elif f.kind == "float":
        if not _is_num(v):
            hint = ""
            if isinstance(v, str) and re.fullmatch(r"[-+]?[0-9.]+e[0-9]+", v.strip()):
                hint = " (YAML reads 25.0e9 as text: write 25.0e+9)"
            raise _err(src, key, f"expected a number, got {v!r}{hint}")
        v = float(v)
        if not math.isfinite(v):
            raise _err(src, key, f"expected a finite number, got {v!r}")
    elif f.kind == "bool":
        if not isinstance(v, bool):
            raise _err(src, key, f"expected true or false, got {v!r}")
        return v
    elif f.kind == "str":
        if not isinstance(v, str):
            raise _err(src, key, f"expected a string, got {v!r}")
        return v
    elif f.kind == "choice":
        if v not in f.choices:
            raise _err(src, key, f"expected one of {', '.join(f.choices)}, got {v!r}")
        return v
    elif f.kind in ("pair_float", "pair_int"):
        want_int = f.kind == "pair_int"
        ok = isinstance(v, (list, tuple)) and len(v) == 2 and all(  # a tuple: the schema default
            (isinstance(x, int) and not isinstance(x, bool)) if want_int else _is_num(x) for x in v)
        if not ok:
            raise _err(src, key, f"expected a list of two {'integers' if want_int else 'numbers'}, got {v!r}")
        return tuple(int(x) for x in v) if want_int else tuple(float(x) for x in v)
    elif f.kind == "cell_list":
        ok = isinstance(v, list) and bool(v) and all(
            isinstance(c, list) and len(c) == 2 and all(isinstance(x, int) and not isinstance(x, bool) for x in c)
            for c in v)
        if not ok:
            raise _err(src, key, f"expected a non-empty list of [row, col] cells, got {v!r}")
        return tuple((int(c[0]), int(c[1])) for c in v)
    elif f.kind == "opt_int_list":
        if not isinstance(v, list) or not all(x is None or (isinstance(x, int) and not isinstance(x, bool) and x >= 0)
                                              for x in v):
            raise _err(src, key, f"expected a list of step numbers >= 0 or null (never), got {v!r}")
        return tuple(v)
    elif f.kind == "geo_origin":
        return _geo_origin(src, key, v)
    elif f.kind == "int_list":
        if not isinstance(v, list) or not all(isinstance(x, int) and not isinstance(x, bool) for x in v):
            raise _err(src, key, f"expected a list of integers, got {v!r}")
        return tuple(v)
    if f.positive and v <= 0:
        raise _err(src, key, f"expected a positive value, got {v!r}")
    if f.lo is not None and v < f.lo:
        raise _err(src, key, f"expected a value >= {f.lo}, got {v!r}")
    if f.hi is not None and v > f.hi:
        raise _err(src, key, f"expected a value <= {f.hi}, got {v!r}")
    return v


GEO_ORIGIN_SCHEMA: dict[str, Field] = {
    "lat": Field("float", lo=-90.0, hi=90.0),
    "lon": Field("float", lo=-180.0, hi=180.0),
    "heading_deg": Field("float", default=0.0),
    "alt_m": Field("float", positive=True),
    "alt_ref": Field("choice", choices=ALT_REFS, default="home"),
}


def _geo_origin(src: str, key: str, v) -> GeoOrigin:
    if not isinstance(v, dict):
        raise _err(src, key, f"expected a mapping of {', '.join(GEO_ORIGIN_SCHEMA)}, got {v!r}")
    _check_keys(src, f"{key}.", v, list(GEO_ORIGIN_SCHEMA),
                [k for k, f in GEO_ORIGIN_SCHEMA.items() if f.default is _REQUIRED])
    if v.get("alt_ref", "home") == "amsl":
        raise _err(src, f"{key}.alt_ref", "amsl is not taken: give alt_m above the take-off point (home), "
                                          "the frame the rUAVs, the fence and the local setpoints use")
    return GeoOrigin(**{k: _check_value(src, f"{key}.{k}", f, v.get(k, f.default))
                        for k, f in GEO_ORIGIN_SCHEMA.items()})


def _check_keys(src: str, where: str, data: dict, allowed, required):
    for k in data:
        if k not in allowed:
            raise _err(src, f"{where}{k}", f"unknown key (expected one of: {', '.join(allowed)})")
    for k in required:
        if k not in data:
            raise _err(src, f"{where}{k}", "missing key")


def _section(src: str, name: str, data: Any) -> dict[str, Any]:
    spec = SCHEMA[name]
    if data is None and name in OPTIONAL_SECTIONS:
        data = {}
    if not isinstance(data, dict):
        raise _err(src, name, f"expected a mapping of {', '.join(spec)}, got {data!r}")
    required = [k for k, f in spec.items() if f.default is _REQUIRED]
    _check_keys(src, f"{name}.", data, list(spec), required)
    return {k: _check_value(src, f"{name}.{k}", f, data.get(k, f.default)) for k, f in spec.items()}


def mission_from_dict(data: Any, source: str = "<memory>") -> Mission:
    """Validate plain data (as parsed from YAML) and build a Mission; raises UserError."""
    src = source
    if not isinstance(data, dict):
        raise UserError(f"{src}: expected a YAML mapping with keys {', '.join(TOP_LEVEL)}")
    _check_keys(src, "", data, TOP_LEVEL,
                [k for k in TOP_LEVEL if k not in OPTIONAL_SECTIONS and k not in ABSENT_IS_NONE])
    if not isinstance(data["name"], str):
        raise _err(src, "name", f"expected a string, got {data['name']!r}")
    step_s = _check_value(src, "step_s", Field("float", positive=True), data["step_s"])
    s = {name: _section(src, name, data.get(name)) for name in SCHEMA
         if name not in ABSENT_IS_NONE or data.get(name) is not None}

    ruavs = data["ruavs"]
    if not isinstance(ruavs, list) or not ruavs:
        raise _err(src, "ruavs", f"expected a non-empty list of {{cell: [row, col]}}, got {ruavs!r}")
    cells = []
    mobility = []
    for i, item in enumerate(ruavs):
        key = f"ruavs[{i}]"
        if not isinstance(item, dict):
            raise _err(src, key, f"expected a mapping {{cell: [row, col]}}, got {item!r}")
        _check_keys(src, f"{key}.", item, RUAV_KEYS, ["cell"])
        cells.append(_check_value(src, f"{key}.cell", Field("pair_int"), item["cell"]))
        mobility.append(_mobility(src, key, item))

    dep = s["deployment"]
    raw_dep = data.get("deployment") or {}
    if dep["origin"] is not None:
        for other in ("origin_ned_m", "ruav_altitude_m"):
            if other in raw_dep:
                what = ("the grid's corner once: deployment.origin (on the map) or deployment.origin_ned_m "
                        "(local NED), not both" if other == "origin_ned_m"
                        else "the rUAVs' altitude once: deployment.origin.alt_m")
                raise _err(src, f"deployment.{other}", f"give {what}")
        dep["origin_ned_m"] = None
        dep["ruav_altitude_m"] = dep["origin"].alt_m
    if "ruav_system_ids" not in raw_dep:
        dep["ruav_system_ids"] = tuple(11 + i for i in range(len(cells)))  # default: 11, 12, ...
    mission = Mission(
        name=data["name"],
        grid=Grid(**s["grid"]),
        ruav_cells=tuple(cells),
        radio=Radio(**s["radio"]),
        battery=Battery(**s["battery"]),
        step_s=step_s,
        reward=Reward(**s["reward"]),
        qlearning=QLearning(**s["qlearning"]),
        deployment=Deployment(**dep),
        failsafe=Failsafe(**s["failsafe"]),
        source=src,
        chargers=Chargers(**s["chargers"]),
        ruav_mobility=tuple(mobility) if any(m.kind != "static" for m in mobility) else (),
        hover_error=HoverError(**s["hover_error"]) if "hover_error" in s else None,
        transit=Transit(**s["transit"]) if "transit" in s else None,
        fence=Fence(**s["fence"]) if "fence" in s else None,
    )
    check_model(mission, src)
    return mission


def _mobility(src: str, key: str, item: dict) -> Mobility:
    """An rUAV's ``mobility`` and the keys that belong to its kind (and no others)."""
    kind = _check_value(src, f"{key}.mobility", Field("choice", choices=MOBILITY_KINDS), item.get("mobility", "static"))
    own = {"static": (), "path": ("path", "every"), "random_walk": ("p",)}[kind]
    for k in ("path", "every", "p"):
        if k in item and k not in own:
            raise _err(src, f"{key}.{k}", f"only for mobility {'path' if k != 'p' else 'random_walk'}, "
                                          f"this rUAV's mobility is {kind}")
        if k in own and k not in item:
            raise _err(src, f"{key}.{k}", f"missing key (mobility {kind} needs {' and '.join(own)})")
    if kind == "path":
        path = _check_value(src, f"{key}.path", Field("cell_list"), item["path"])
        every = _check_value(src, f"{key}.every", Field("int", positive=True), item["every"])
        return Mobility(kind, path=path, every=every)
    if kind == "random_walk":
        return Mobility(kind, p=_check_value(src, f"{key}.p", Field("float", lo=0.0, hi=1.0), item["p"]))
    return Mobility()


def max_summed_power_w(m: Mission) -> float:
    """The most power any rUAV could receive: K chargers on the K distinct cells nearest one cell.

    Checked over every cell (a moving rUAV may be anywhere); for one charger it is the overhead power.
    """
    from companion.core.power import received_power_w  # local: power imports nothing from here

    g = m.grid
    k = m.chargers.count
    if k == 1:
        return float(received_power_w(m, m.radio.separation_m))
    rows = np.arange(g.n_cells) // g.cols
    cols = np.arange(g.n_cells) % g.cols
    best = 0.0
    for r in range(g.rows):
        for c in range(g.cols):
            d = np.sqrt(((rows - r) * g.cell_size_m) ** 2 + ((cols - c) * g.cell_size_m) ** 2
                        + m.radio.separation_m**2)
            best = max(best, float(np.sort(received_power_w(m, d))[::-1][:k].sum()))
    return best


def _check_cells(src: str, key: str, cells, g: Grid, distinct: bool) -> None:
    seen: dict[tuple[int, int], int] = {}
    for j, (r, c) in enumerate(cells):
        if not (0 <= r < g.rows and 0 <= c < g.cols):
            raise _err(src, f"{key}[{j}]", f"({r}, {c}) is outside the {g.rows} x {g.cols} grid")
        if distinct and (r, c) in seen:
            raise _err(src, f"{key}[{j}]", f"({r}, {c}) is listed twice (at {seen[(r, c)]}); cells must be distinct")
        seen[(r, c)] = j


def check_fleet(m: Mission, src: str) -> None:
    """Chargers and mobility: counts that fit, cells on the grid, paths that step between neighbours."""
    g, ch = m.grid, m.chargers
    if ch.count > g.n_cells:
        raise _err(src, "chargers.count", f"{ch.count} chargers do not fit {g.n_cells} cells (one per cell)")
    for name in ("start_cells", "static_cells"):
        cells = getattr(ch, name)
        if cells is None:
            continue
        if len(cells) != ch.count:
            raise _err(src, f"chargers.{name}", f"expected {ch.count} cells (one per charger), got {len(cells)}")
        _check_cells(src, f"chargers.{name}", cells, g, distinct=True)
    if ch.dropout_steps is not None and len(ch.dropout_steps) != ch.count:
        raise _err(src, "chargers.dropout_steps",
                   f"expected {ch.count} entries (one per charger, null for never), got {len(ch.dropout_steps)}")
    if ch.count > 1 and m.deployment.start_cell is not None:
        raise _err(src, "deployment.start_cell", "one charger's start cell; a fleet lists chargers.start_cells")
    for i in range(m.n_ruavs):
        mob = m.mobility(i)
        if mob.kind != "path":
            continue
        key = f"ruavs[{i}].path"
        _check_cells(src, key, mob.path, g, distinct=False)
        if tuple(mob.path[0]) != tuple(m.ruav_cells[i]):
            raise _err(src, key, f"must start at the rUAV's cell {list(m.ruav_cells[i])}, "
                                 f"starts at {list(mob.path[0])}")
        for j, a in enumerate(mob.path):
            b = mob.path[(j + 1) % len(mob.path)]
            if max(abs(a[0] - b[0]), abs(a[1] - b[1])) > 1:
                raise _err(src, f"{key}[{j}]", f"{list(a)} -> {list(b)}: a path steps to a neighbouring cell "
                                               "(the last cell back to the first too)")


def check_hover_error(m: Mission, src: str) -> None:
    """A hover error the expected-power model covers: one charger, static rUAVs, the charger above them."""
    he = m.hover_error
    if he is None:
        return
    if not m.is_paper_shaped:
        raise _err(src, "hover_error", "only for one charger and static rUAVs (the fleet engine's power table "
                                       "does not model it)")
    if he.horizontal_rms_m > m.grid.cell_size_m / 2:
        raise _err(src, "hover_error.horizontal_rms_m",
                   f"{he.horizontal_rms_m} m is more than half a cell ({m.grid.cell_size_m / 2} m): the charger "
                   "would not be hovering over its cell")
    h = m.radio.separation_m
    if abs(he.vertical_mean_m) + 3.0 * he.vertical_sd_m >= h:
        raise _err(src, "hover_error.vertical_sd_m",
                   f"|vertical_mean_m| + 3 * vertical_sd_m = {abs(he.vertical_mean_m) + 3.0 * he.vertical_sd_m:.3g} m "
                   f"must be below radio.separation_m ({h} m): the model keeps the charger above the rUAVs")


def check_transit(m: Mission, src: str) -> None:
    """A transit term the model covers: one charger, static rUAVs, 0 <= kept <= lost <= step."""
    tr = m.transit
    if tr is None:
        return
    if not m.is_paper_shaped:
        raise _err(src, "transit", "only for one charger and static rUAVs (the fleet engine does not model it)")
    for kind in ("orthogonal", "diagonal"):
        lost, kept = getattr(tr, f"{kind}_lost_s"), getattr(tr, f"{kind}_kept_s")
        if lost > m.step_s:
            raise _err(src, f"transit.{kind}_lost_s", f"{lost} s is longer than the step (step_s {m.step_s} s)")
        if kept > lost:
            raise _err(src, f"transit.{kind}_kept_s", f"{kept} s is more than {kind}_lost_s ({lost} s): the charger "
                                                      "cannot harvest over both cells at once")


def check_model(m: Mission, src: str) -> None:
    """Cross-field rules: rUAVs on the grid and apart, battery ranges, an episode that ends."""
    g = m.grid
    seen: dict[tuple[int, int], int] = {}
    for i, (r, c) in enumerate(m.ruav_cells):
        if not (0 <= r < g.rows and 0 <= c < g.cols):
            raise _err(src, f"ruavs[{i}].cell", f"({r}, {c}) is outside the {g.rows} x {g.cols} grid")
        if (r, c) in seen:
            raise _err(src, f"ruavs[{i}].cell", f"({r}, {c}) already holds ruavs[{seen[(r, c)]}]; one rUAV per cell")
        seen[(r, c)] = i
    b = m.battery
    if b.reserve_wh >= b.capacity_wh:
        raise _err(src, "battery.reserve_wh",
                   f"must be below battery.capacity_wh ({b.capacity_wh}), got {b.reserve_wh}")
    lo, hi = b.init_range_wh
    if not (b.reserve_wh <= lo <= hi <= b.capacity_wh):
        raise _err(src, "battery.init_range_wh",
                   f"expected [low, high] with reserve ({b.reserve_wh}) <= low <= high <= capacity "
                   f"({b.capacity_wh}), got [{lo}, {hi}]")
    check_fleet(m, src)
    max_pr = max_summed_power_w(m)
    if max_pr >= b.consumption_w:
        where = "charger overhead" if m.chargers.count == 1 else f"{m.chargers.count} chargers on the nearest cells"
        raise _err(src, "radio.pt_w",
                   f"max received power {max_pr:.3g} W ({where}) must be below battery.consumption_w "
                   f"({b.consumption_w} W), or the episode never ends")
    d = m.deployment
    if len(d.ruav_system_ids) != m.n_ruavs:
        raise _err(src, "deployment.ruav_system_ids",
                   f"expected {m.n_ruavs} ids (one per rUAV), got {len(d.ruav_system_ids)}")
    if len(set(d.ruav_system_ids)) != len(d.ruav_system_ids) or not all(1 <= x <= 255 for x in d.ruav_system_ids):
        raise _err(src, "deployment.ruav_system_ids", f"expected distinct ids in 1..255, got {list(d.ruav_system_ids)}")
    if d.start_cell is not None and not (0 <= d.start_cell[0] < g.rows and 0 <= d.start_cell[1] < g.cols):
        raise _err(src, "deployment.start_cell", f"{list(d.start_cell)} is outside the {g.rows} x {g.cols} grid")
    check_hover_error(m, src)
    check_transit(m, src)
    f = m.failsafe
    if f.altitude_min_m >= f.altitude_max_m:
        raise _err(src, "failsafe.altitude_min_m", f"must be below failsafe.altitude_max_m ({f.altitude_max_m})")
    alt = d.ruav_altitude_m + m.radio.separation_m
    if not (f.altitude_min_m <= alt <= f.altitude_max_m):
        raise _err(src, "deployment.ruav_altitude_m",
                   f"charging altitude {alt} m (rUAV altitude + separation) is outside the failsafe altitude band "
                   f"[{f.altitude_min_m}, {f.altitude_max_m}]")


def load_mission(path: str | Path) -> Mission:
    """Read, parse and validate a mission YAML; every failure is a UserError naming the file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UserError(f"{p}: mission file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise UserError(f"{p}: cannot read mission file: {e}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise UserError(f"{p}: not valid YAML: {' '.join(str(e).split())}") from None
    return mission_from_dict(data, str(p))
