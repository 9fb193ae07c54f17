"""The compiled engine: numba kernels stepping every mission (docs/model.md)."""
