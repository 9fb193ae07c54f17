"""Fleets of chargers and moving rUAVs (MODEL.md, "Fleets"): engine, baselines, evaluator, learners."""
