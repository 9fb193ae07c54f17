"""pymavlink set up once for the whole project: MAVLink 2, ardupilotmega dialect (a superset of common).

pymavlink chooses MAVLink 1 or 2 from the MAVLINK20 environment variable when it is first
imported, so every module gets ``mavutil`` from here, never directly.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("MAVLINK_DIALECT", "ardupilotmega")

from pymavlink import mavutil

mavutil.set_dialect("ardupilotmega")
mavlink = mavutil.mavlink

__all__ = ["mavlink", "mavutil"]
