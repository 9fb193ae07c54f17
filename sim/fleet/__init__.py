"""Fleets of chargers and moving rUAVs (docs/model.md, "Fleets"): engine, baselines, evaluator, learners."""
