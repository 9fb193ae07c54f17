"""Missions as environments: Gymnasium (one charger, fleets) and PettingZoo (fleets)."""
