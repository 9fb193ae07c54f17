"""Offline half and stand-ins: episode engine, trainer, evaluator, figures, Gymnasium env,
MAVLink mock vehicle and rUAV telemetry emulator. Imports ``companion``'s definitions."""

import os

# One BLAS thread unless the user says otherwise. The offline matrices are small (a DQN update is a
# 512 x 128 product), and OpenBLAS's threads, one per core, spin against each other and against the
# sweeps' worker processes on a loaded machine: one DQN update took 44.9 ms with the default and
# 4.7 ms with one thread (2 cores, load 5-7). OpenBLAS reads this when numpy loads, so it is set
# here, the first thing `tuav` (sim.cli) imports; a numpy loaded earlier keeps its own setting.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
