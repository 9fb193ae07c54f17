"""The model of docs/model.md as plain Python: the reference step, the fleet twin, the measured terms."""
