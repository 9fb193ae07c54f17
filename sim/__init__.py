"""Offline half and stand-ins: episode engine, trainer, evaluator, figures, Gymnasium env,
MAVLink mock vehicle and rUAV telemetry emulator. Imports ``companion``'s definitions."""
