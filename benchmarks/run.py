"""``make bench``: runs every ``benchmarks/bench_*.py`` module's ``run() -> dict`` and merges the
figures into ``results/bench.json`` (one top-level key per module)."""

from __future__ import annotations

import importlib
import json
import pkgutil
import sys
import time
from pathlib import Path

import benchmarks

OUT = Path(__file__).resolve().parents[1] / "results" / "bench.json"


def main(argv: list[str]) -> int:
    only = set(argv)
    names = sorted(m.name for m in pkgutil.iter_modules(benchmarks.__path__) if m.name.startswith("bench_"))
    results = json.loads(OUT.read_text()) if OUT.exists() else {}
    for name in names:
        key = name.removeprefix("bench_")
        if only and key not in only:
            continue
        print(f"== bench {key}", flush=True)
        t0 = time.perf_counter()
        results[key] = importlib.import_module(f"benchmarks.{name}").run()
        results[key]["bench_wall_s"] = round(time.perf_counter() - t0, 2)
        print(json.dumps(results[key], indent=2), flush=True)
    results["machine"] = {"python": sys.version.split()[0], "platform": sys.platform}
    OUT.parent.mkdir(parents=True, exist_ok=True)
    tmp = OUT.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(results, indent=2, sort_keys=True) + "\n")
    tmp.replace(OUT)
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
