"""No module reaches into another module's private names: no ``from m import _name``, no
``m._name`` on an imported module ``m`` and no ``obj._name`` on another module's object, in sim/,
companion/ and tests/ (dunder names and a module's use of its own names are fine). A leading
underscore is how a module says "not my interface"; this keeps the saying true."""

from __future__ import annotations

import ast
import importlib
import importlib.util
import inspect
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCANNED = ("sim", "companion", "tests")

# Files whose private-name use is left as it is, for now, because they are being rewritten:
# TODO: sim/learn/dqn.py, dqfd.py and residual.py share dqn's private helpers (dqfd and residual
# import them); the DQN family's one shared training loop replaces them.
BEING_REWRITTEN = {"sim/learn/dqn.py", "sim/learn/dqfd.py", "sim/learn/residual.py"}
# TODO: tests of dqn's insides, kept until the DQN family's rewrite (above) makes these public or
# drops them: the gradient against finite differences, and the trainer's own evaluation episodes.
WAITING_FOR_THE_DQN_REWRITE = {("tests/test_fleet_policies.py", "dqn._grads"),
                               ("tests/test_fleet_residual.py", "dqn._episodes")}
# Private by name only: documented parts of the standard library's interface.
STDLIB_INTERFACE = {"os._exit", "sys._getframe"}


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _module_name(rel: str) -> str:
    parts = list(Path(rel).with_suffix("").parts)
    if parts[0] == "tests":  # the tests import each other's support modules by their bare names
        parts = parts[1:]
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _is_module(dotted: str) -> bool:
    parts = dotted.split(".")
    for base in (ROOT, ROOT / "tests"):
        p = base.joinpath(*parts)
        if p.with_suffix(".py").is_file() or (p / "__init__.py").is_file():
            return True
    try:
        return importlib.util.find_spec(dotted) is not None
    except (ImportError, ValueError):
        return False


def _module_at(module: str, rest: str) -> str | None:
    """The module that ``module.rest`` names (a submodule, or a module another module imported), if it is one."""
    dotted = ".".join(filter(None, [module, rest]))
    if _is_module(dotted):
        return dotted
    try:
        obj = importlib.import_module(module)
    except ImportError:
        return None
    for part in rest.split("."):
        obj = getattr(obj, part, None)
    return obj.__name__ if inspect.ismodule(obj) else None


ALLOWED_ON_OBJECTS = WAITING_FOR_THE_DQN_REWRITE


def _own(value: ast.expr, classes: set[str]) -> bool:
    """``value`` is the object itself (self, cls, super()) or a class of this module (its instances'
    private attributes are this module's own; this scan knows an instance by its constructor call)."""
    if isinstance(value, ast.Name):
        return value.id in ("self", "cls") or value.id in classes
    if isinstance(value, ast.Call) and isinstance(value.func, ast.Name):
        return value.func.id in ("super", *classes)
    return False


def _absolute(node: ast.ImportFrom, here: str, is_package: bool) -> str:
    if not node.level:
        return node.module or ""
    base = here.split(".")
    base = base if is_package else base[:-1]
    base = base[:len(base) - (node.level - 1)]
    return ".".join([*base, *([node.module] if node.module else [])])


def _dotted(node: ast.expr) -> str | None:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        inner = _dotted(node.value)
        return None if inner is None else f"{inner}.{node.attr}"
    return None


def violations(text: str, rel: str) -> list[str]:
    """Each use of another module's private name in the module at ``rel`` (from the repository root)."""
    here = _module_name(rel)
    tree = ast.parse(text, rel)
    out: list[str] = []
    modules: dict[str, str] = {}  # a name bound to an imported module -> that module
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.asname:
                    modules[a.asname] = a.name
                else:
                    modules[a.name.split(".")[0]] = a.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom):
            source = _absolute(node, here, rel.endswith("__init__.py"))
            for a in node.names:
                if _private(a.name) and source != here:
                    out.append(f"{rel}:{node.lineno}: from {source} import {a.name}")
                elif a.name != "*" and _is_module(f"{source}.{a.name}"):
                    modules[a.asname or a.name] = f"{source}.{a.name}"
    classes = {n.name for n in ast.walk(tree) if isinstance(n, ast.ClassDef)}
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _private(node.attr):
            dotted = _dotted(node.value)
            if dotted is None or dotted.split(".")[0] not in modules:
                if not _own(node.value, classes) and (rel, ast.unparse(node)) not in ALLOWED_ON_OBJECTS:
                    out.append(f"{rel}:{node.lineno}: {ast.unparse(node)} (an object's)")
                continue
            head, _, rest = dotted.partition(".")
            target = _module_at(modules[head], rest)
            if (target is not None and target != here and f"{target}.{node.attr}" not in STDLIB_INTERFACE
                    and (rel, f"{dotted}.{node.attr}") not in WAITING_FOR_THE_DQN_REWRITE):
                out.append(f"{rel}:{node.lineno}: {dotted}.{node.attr}")
    return sorted(out, key=lambda v: int(v.split(":")[1]))


def _scanned_files() -> list[Path]:
    return sorted(p for d in SCANNED for p in (ROOT / d).rglob("*.py")
                  if p.relative_to(ROOT).as_posix() not in BEING_REWRITTEN)


def test_no_module_uses_another_modules_private_names():
    found = [v for p in _scanned_files()
             for v in violations(p.read_text(encoding="utf-8"), p.relative_to(ROOT).as_posix())]
    assert not found, "private names used across modules:\n" + "\n".join(found)


def test_the_scan_sees_each_kind():
    """The scan flags an import of a private name, one on an imported module and one on another
    object, and leaves dunders and a module's own objects alone."""
    probe = ("import json\nimport sim.cli as cli\nfrom companion.core.mission import _x\n"
             "from sim.model import fleet_reference as ref\nfrom private_names_probe_other import __doc__\n"
             "class Mine:\n    def f(self):\n        return self._a, Mine()._b, super()._c\n"
             "a = json._default_decoder\nb = cli.__name__\nd = cli._z\ne = ref.network_policy._obs_cells\n"
             "f = some_object._y\n")
    found = violations(probe, "tests/probe.py")
    assert [f.split(": ", 1)[1] for f in found] == ["from companion.core.mission import _x", "json._default_decoder",
                                                    "cli._z", "ref.network_policy._obs_cells",
                                                    "some_object._y (an object's)"]
