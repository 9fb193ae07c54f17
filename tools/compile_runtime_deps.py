"""Write the .pyc files of the runtime dependencies every process imports (the companion's pymavlink,
numpy, pyyaml; the offline half's numba and llvmlite) once, at install (``make .venv/.installed``).

With PYTHONDONTWRITEBYTECODE set (as on the shared development machine) Python never caches them,
so every process (the companion, the mock vehicle, the rUAV emulator, each test's) compiled
pymavlink's 1 MB dialect module and numpy again at start-up: ~1 s of CPU and, on a loaded 2-core
machine, ~5 s of wall time per process (measured: 5.2 s -> 0.6 s for ``from companion.mavlink
import mavlink``); numba's import took 1.0 s of CPU in every `tuav train`, sweep and reproduce
worker (0.4 s with its .pyc: `tuav train` 1.5 -> 0.6 s, measured). uv would compile every installed
package (Ray and all: minutes); these five are the ones the processes import (~5 s at install).
"""

from __future__ import annotations

import compileall
import importlib
import sys
from pathlib import Path

PACKAGES = ("pymavlink", "numpy", "yaml", "numba", "llvmlite")


def main() -> int:
    """Always 0: a file that does not compile (none today) is not imported either; that is for the
    package, not the install, to fail on."""
    for name in PACKAGES:
        root = Path(importlib.import_module(name).__file__).parent
        compileall.compile_dir(str(root), quiet=1, workers=0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
