"""Experiments: the paper's reproduction, its figures, the fleet table and sweeps."""
