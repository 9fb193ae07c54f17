"""Evaluation of policies on common random numbers, the baselines and fleet policy files."""
