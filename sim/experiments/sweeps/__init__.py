"""Sweeps: many trainings and evaluations from one spec, resumable, on local cores or a Ray cluster.

``spec`` (the YAML spec, its points and their keys), ``point`` (compute one point: sim.learn.qlearning and
sim.evaluate.charger, as a single run does), ``batching`` (points per task), ``executors`` (local pool or
Ray), ``store`` (atomic per-point files, the tidy table), ``runner`` (skip, batch, run, store,
assemble). ``reproduce.yaml`` is the shipped spec behind ``tuav reproduce``.
"""

from pathlib import Path

REPRODUCE_SPEC = Path(__file__).resolve().parent / "reproduce.yaml"
