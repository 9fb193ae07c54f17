"""A sweep spec (YAML) and its expansion into points, each with its full resolved config.

A *point* is one thing to compute: a learned policy (train one learner from one seed, then
evaluate its greedy policy) or a reference policy (evaluate only), in one *setting* (a mission
with its overrides, plus the evaluation conditions). Its config is plain JSON data holding
everything the numbers depend on (the whole mission, the learner's parameters, the seed, the
evaluation episodes and seed), and its key is a hash of that config: the same point always gets
the same key, whichever spec, order or machine produced it. That key is what makes a sweep
resumable and exactly-once (sim.experiments.sweeps.store).

Spec keys (docs/sweeps.md has a worked example):

    missions:   {NAME: path, ...}   base missions (paths relative to the spec file)
    cases:      [{mission: NAME, KEY: value, ...}, ...]   optional; default: each mission once
    grid:       {KEY: [values], ...}   optional; every combination, applied on top of each case
    learners:   [paper, decay]   training protocols (sim.learn.qlearning.PROTOCOLS) and/or network
                learners (dqn, dqfd, residual: sim.learn.registry); [] for none
    seeds:      [0, 1, 2] or {start: 0, count: 3}   training seeds of each learner
    policies:   [random, static, oracle, no-charge]   reference policies evaluated per setting
    training:   {episodes: N}   optional; N training episodes (the eps schedule is stretched)
    evaluation: {episodes: E, seed: S}   common evaluation conditions of every setting

A KEY is a dotted mission key (``radio.pt_w``, ``radio.separation_m``, ``qlearning.gamma``,
``ruavs``, ...), ``learner`` (a learner name, in ``cases`` or ``grid`` instead of ``learners``)
or ``learner.FIELD``: for a protocol a field of sim.learn.qlearning.Protocol (``alpha``, ``gamma``,
``episodes``, ...), for a network learner a field of sim.learn.deep_q.DQNConfig (``learning_rate``,
``hidden``, ``prior_bonus``, ...; the ``tuav train`` flags).
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import hashlib
import importlib.util
import itertools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from companion.core.errors import UserError
from companion.core.mission import load_mission, mission_from_dict

POINT_FORMAT = "tuav-sweep-point"
POINT_VERSION = 1
TOP_KEYS = ("missions", "cases", "grid", "learners", "seeds", "policies", "training", "evaluation")
LEARNED = "learned"


@dataclass(frozen=True)
class Point:
    key: str  # hash of config: the point's identity
    config: dict[str, Any]  # full resolved config (JSON data): what run_point needs, nothing else
    labels: dict[str, Any]  # the spec's own variables for this point (mission name, swept keys): table columns

    @property
    def setting_key(self) -> str:
        return setting_key(self.config)


def canonical_json(data: Any) -> str:
    return json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=False)


def _hash(data: Any) -> str:
    return hashlib.sha256(canonical_json(data).encode()).hexdigest()[:20]


# The modules a point's numbers come from. Their source (and the numpy and numba versions) is part of
# every point key, so that points stored by other code (an engine fix, a changed learner, another
# numba) are never mistaken for finished ones.
SCIENCE_MODULES = ("sim.experiments.sweeps.point", "sim.learn.qlearning", "sim.evaluate.charger", "sim.engine.kernels",
                   "sim.model.reference", "companion.core.mission", "companion.core.grid", "companion.core.power",
                   "sim.learn.deep_q", "sim.learn.mlp", "sim.learn.dqn", "sim.learn.dqfd", "sim.learn.residual",
                   "sim.learn.registry", "sim.evaluate.fleet", "sim.evaluate.occupancy",
                   "companion.core.network_policy")


NUMERIC_PACKAGES = ("numpy", "numba")  # their versions too: another LLVM or numpy may round differently


@functools.cache
def code_fingerprint() -> str:
    import importlib.metadata as md

    h = hashlib.sha256()
    for pkg in NUMERIC_PACKAGES:
        try:
            h.update(f"{pkg}=={md.version(pkg)}\0".encode())
        except md.PackageNotFoundError:
            h.update(f"{pkg} missing\0".encode())
    for name in SCIENCE_MODULES:
        spec = importlib.util.find_spec(name)
        if spec is None or spec.origin is None:
            raise RuntimeError(f"SCIENCE_MODULES: no module {name} (moved? update the list)")
        h.update(name.encode() + b"\0" + Path(spec.origin).read_bytes() + b"\0")
    return h.hexdigest()[:16]


def point_key(config: dict) -> str:
    return _hash({"config": config, "code": code_fingerprint()})


def setting_key(config: dict) -> str:
    """Points of one setting share the mission and the evaluation conditions (paired comparisons)."""
    return _hash({"mission": config["mission"], "evaluation": config["evaluation"]})


def make_point(mission: dict, policy: str, learner: dict | None, seed: int | None, evaluation: dict,
               labels: dict | None = None) -> Point:
    """The one constructor of points: used by spec expansion and by ``tuav reproduce``'s config."""
    config = {"format": POINT_FORMAT, "version": POINT_VERSION, "mission": mission, "policy": policy,
              "learner": learner, "seed": None if seed is None else int(seed),
              "evaluation": {"episodes": int(evaluation["episodes"]), "seed": int(evaluation["seed"])}}
    return Point(point_key(config), config, dict(labels or {}))


# ---------------------------------------------------------------- loading and checking


def _err(src: str, key: str, msg: str) -> UserError:
    return UserError(f"{src}: {key}: {msg}")


def load_spec(path: str | Path) -> dict[str, Any]:
    """Read a spec YAML; mission paths are resolved against the spec's folder. Raises UserError."""
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise UserError(f"{p}: sweep spec not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise UserError(f"{p}: cannot read sweep spec: {e}") from None
    except yaml.YAMLError as e:
        raise UserError(f"{p}: not valid YAML: {' '.join(str(e).split())}") from None
    if not isinstance(data, dict):
        raise UserError(f"{p}: expected a YAML mapping with keys {', '.join(TOP_KEYS)}")
    data = dict(data)
    missions = data.get("missions")
    if isinstance(missions, dict):
        data["missions"] = {k: str((p.parent / v).resolve()) if isinstance(v, str) else v for k, v in missions.items()}
    data["_source"] = str(p)
    return data


def _int_list(src: str, key: str, v) -> list[int]:
    if isinstance(v, dict):
        if set(v) != {"start", "count"} or not all(isinstance(v[k], int) and not isinstance(v[k], bool) for k in v) \
                or v["count"] < 1:
            raise _err(src, key, f"expected a list of integers or {{start: S, count: N >= 1}}, got {v!r}")
        return list(range(v["start"], v["start"] + v["count"]))
    if not isinstance(v, list) or not v or not all(isinstance(x, int) and not isinstance(x, bool) for x in v):
        raise _err(src, key, f"expected a non-empty list of integers, got {v!r}")
    if len(set(v)) != len(v):
        raise _err(src, key, f"repeated seeds in {v!r}")
    return list(v)


def _positive_int(src: str, key: str, v) -> int:
    if not isinstance(v, int) or isinstance(v, bool) or v < 1:
        raise _err(src, key, f"expected a positive integer, got {v!r}")
    return v


def _set_dotted(d: dict, dotted: str, value, src: str, where: str) -> None:
    parts = dotted.split(".")
    node = d
    for i, part in enumerate(parts):
        if not isinstance(node, dict) or part not in node:
            have = ", ".join(node) if isinstance(node, dict) else "nothing (not a section)"
            raise _err(src, where, f"{'.'.join(parts[: i + 1])!r} is not a mission key (expected one of: {have})")
        if i == len(parts) - 1:
            node[part] = value
        else:
            node = node[part]


def _network_params(name: str, overrides: dict, episodes: int | None, src: str, where: str) -> dict:
    """A network learner's DQNConfig, its defaults with the spec's ``learner.FIELD`` values, as JSON data."""
    from sim.learn.deep_q import config_fields
    from sim.learn.registry import configured

    fields = {f.name: f for f in config_fields()}
    values = {} if episodes is None else {"episodes": episodes}
    for k, v in overrides.items():
        key = f"{where}.learner.{k}"
        want = fields[k].type if k in fields else None
        if want == "tuple[int, ...]":
            if not isinstance(v, list) or not all(isinstance(x, int) and not isinstance(x, bool) for x in v):
                raise _err(src, key, f"expected a list of layer widths, got {v!r}")
        elif want == "int":
            if not isinstance(v, int) or isinstance(v, bool):
                raise _err(src, key, f"expected an integer, got {v!r}")
        elif want is not None and not (isinstance(v, (int, float)) and not isinstance(v, bool)):
            raise _err(src, key, f"expected a number, got {v!r}")
        values[k] = float(v) if want in ("float", "float | None") else v
    cfg = configured(name, values, f"{src}: {where}.learner.")
    return {"name": name, **{k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(cfg).items()}}


def _learner_params(name: str, mission, overrides: dict, episodes: int | None, src: str, where: str) -> dict:
    from sim.learn.qlearning import Protocol, get_protocol
    from sim.learn.registry import NAMES

    if name in NAMES:
        return _network_params(name, overrides, episodes, src, where)
    try:
        proto = get_protocol(name, mission)
    except UserError as e:
        raise _err(src, where, str(e).removeprefix("--protocol: ")) from None
    if episodes is not None:
        proto = proto.with_episodes(episodes)
    fields = {f.name: f for f in dataclasses.fields(Protocol)}
    for k, v in overrides.items():
        if k not in fields or k == "name":
            raise _err(src, f"{where}.learner.{k}", f"unknown learner key (expected one of: "
                                                    f"{', '.join(f for f in fields if f != 'name')})")
        if k == "episodes":
            proto = proto.with_episodes(_positive_int(src, f"{where}.learner.episodes", v))
        else:
            want = fields[k].type
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) if want in ("float", "int") \
                else isinstance(v, str)
            if not ok or (want == "int" and not isinstance(v, int)):
                what = "a number" if want != "str" else "text"
                raise _err(src, f"{where}.learner.{k}", f"expected {what}, got {v!r}")
            proto = dataclasses.replace(proto, **{k: float(v) if want == "float" else v})
    bounds = {"alpha": (0.0, 1.0, False), "gamma": (0.0, 1.0, True), "eps_start": (0.0, 1.0, True),
              "eps_end": (0.0, 1.0, True), "alpha_min": (0.0, 1.0, True), "alpha_decay": (0.0, float("inf"), True)}
    for k, (lo, hi, lo_ok) in bounds.items():
        v = getattr(proto, k)
        if not (lo <= v <= hi) or (v == lo and not lo_ok):
            opening = "[" if lo_ok else "("
            raise _err(src, f"{where}.learner.{k}", f"expected a value in {opening}{lo:g}, {hi:g}], got {v!r}")
    if proto.eps_zero_episode < 1:
        raise _err(src, f"{where}.learner.eps_zero_episode",
                   f"expected a positive integer, got {proto.eps_zero_episode}")
    return proto.to_dict()


def _label(v):
    return v if isinstance(v, (int, float, str, bool)) or v is None else canonical_json(v)


def expand(spec: dict[str, Any]) -> list[Point]:
    """Every point of a spec, in a fixed order (cases, grid, learners, seeds; then policies)."""
    src = spec.get("_source", "<spec>")
    for k in spec:
        if k not in TOP_KEYS and k != "_source":
            raise _err(src, k, f"unknown key (expected one of: {', '.join(TOP_KEYS)})")
    missions = spec.get("missions")
    if not isinstance(missions, dict) or not missions:
        raise _err(src, "missions", f"expected a mapping NAME: path of at least one mission, got {missions!r}")
    base = {}
    for name, path in missions.items():
        if not isinstance(path, str):
            raise _err(src, f"missions.{name}", f"expected a path to a mission YAML, got {path!r}")
        try:
            base[name] = load_mission(path)
        except UserError as e:
            raise UserError(f"{src}: missions.{name}: {e}") from None

    cases = spec.get("cases")
    if cases is None:
        cases = [{"mission": n} for n in missions]
    if not isinstance(cases, list) or not cases or not all(isinstance(c, dict) for c in cases):
        raise _err(src, "cases", f"expected a non-empty list of mappings {{mission: NAME, KEY: value}}, got {cases!r}")
    grid = spec.get("grid") or {}
    if not isinstance(grid, dict) or not all(isinstance(v, list) and v for v in grid.values()):
        raise _err(src, "grid", f"expected a mapping KEY: [non-empty list of values], got {grid!r}")

    learners = spec.get("learners", [])
    if not isinstance(learners, list) or not all(isinstance(x, str) for x in learners):
        raise _err(src, "learners", f"expected a list of learner names, got {learners!r}")
    seeds = _int_list(src, "seeds", spec.get("seeds", [0]))
    from sim.evaluate.charger import POLICY_NAMES

    policies = spec.get("policies", [])
    if not isinstance(policies, list) or not all(p in POLICY_NAMES for p in policies) \
            or len(set(policies)) != len(policies):
        raise _err(src, "policies",
                   f"expected a list of distinct names from {', '.join(POLICY_NAMES)}, got {policies!r}")
    training = spec.get("training") or {}
    if not isinstance(training, dict) or set(training) - {"episodes"}:
        raise _err(src, "training", f"expected a mapping {{episodes: N}}, got {training!r}")
    episodes = training.get("episodes")
    if episodes is not None:
        episodes = _positive_int(src, "training.episodes", episodes)
    ev = spec.get("evaluation") or {}
    if not isinstance(ev, dict) or set(ev) - {"episodes", "seed"}:
        raise _err(src, "evaluation", f"expected a mapping {{episodes: E, seed: S}}, got {ev!r}")
    evaluation = {"episodes": _positive_int(src, "evaluation.episodes", ev.get("episodes", 10_000)),
                  "seed": ev.get("seed", 0)}
    if not isinstance(evaluation["seed"], int) or isinstance(evaluation["seed"], bool):
        raise _err(src, "evaluation.seed", f"expected an integer, got {evaluation['seed']!r}")

    points: list[Point] = []
    seen: set[str] = set()

    def add(pt: Point) -> None:
        if pt.key not in seen:  # the same science reached twice (e.g. a case and a grid value agree)
            seen.add(pt.key)
            points.append(pt)

    grid_keys = list(grid)
    for ci, case in enumerate(cases):
        where = f"cases[{ci}]"
        if case.get("mission") not in base:
            raise _err(src, f"{where}.mission", f"expected one of the missions ({', '.join(base)}), got "
                                                f"{case.get('mission')!r}")
        for combo in itertools.product(*(grid[k] for k in grid_keys)):
            overrides = {k: v for k, v in case.items() if k != "mission"}
            overrides.update(zip(grid_keys, combo, strict=True))
            w = where if not grid_keys else f"{where} x grid"
            mission_overrides = {k: v for k, v in overrides.items() if k != "learner" and not k.startswith("learner.")}
            md = copy.deepcopy(base[case["mission"]].to_dict())
            for k, v in mission_overrides.items():
                _set_dotted(md, k, v, src, f"{w}: {k}")
            try:
                mission = mission_from_dict(md, f"{src}: {w}")
            except UserError as e:
                raise UserError(str(e)) from None
            md = mission.to_dict()  # normalised (floats as floats), so equal science gives equal keys
            labels = {"mission": case["mission"], **{k: _label(v) for k, v in mission_overrides.items()}}
            names = [overrides["learner"]] if "learner" in overrides else learners
            learner_overrides = {k.removeprefix("learner."): v for k, v in overrides.items()
                                 if k.startswith("learner.")}
            for name in names:
                params = _learner_params(name, mission, learner_overrides, episodes, src, w)
                for s in seeds:
                    add(make_point(md, LEARNED, params, s, evaluation,
                                   {**labels, "learner": name,
                                    **{f"learner.{k}": _label(v) for k, v in learner_overrides.items()}}))
            for pol in policies:
                add(make_point(md, pol, None, None, evaluation, labels))
    if not points:
        raise _err(src, "learners", "the spec has no points (no learners and no policies)")
    return points
