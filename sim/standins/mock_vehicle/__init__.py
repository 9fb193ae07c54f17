"""A lightweight MAVLink 2 multicopter (PX4 or ArduPilot flavour) for tests, the demo and CI.

``tuav mock-vehicle`` runs it as a process (sim/commands/mock_vehicle.py); tests may also run a
:class:`MockVehicleServer` in a thread.
"""

from sim.standins.mock_vehicle.flavours import ARDUPILOT, FLAVOURS, PX4, Flavour
from sim.standins.mock_vehicle.server import MockVehicleServer, ServerConfig
from sim.standins.mock_vehicle.vehicle import MockVehicle, VehicleConfig

__all__ = ["ARDUPILOT", "FLAVOURS", "PX4", "Flavour", "MockVehicle", "MockVehicleServer", "ServerConfig",
           "VehicleConfig"]
