"""The mock vehicle's outgoing telemetry: one builder per message id, from the vehicle's state at
vehicle time ``now_s`` (every timestamp is derived from it). A mixin of
:class:`sim.standins.mock_vehicle.vehicle.MockVehicle`."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import ClassVar

from companion.mavlink import mavlink

# PX4 SITL's default home (Zurich); the global position is derived from the local one around it.
EARTH_RADIUS_M = 6378137.0
REF_LAT_DEG = 47.397742
REF_LON_DEG = 8.545594
FULL_ATTITUDE_Q = (1.0, 0.0, 0.0, 0.0)
SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
           | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
           | mavlink.MAV_SYS_STATUS_AHRS | mavlink.MAV_SYS_STATUS_PREARM_CHECK)
REF_ALT_AMSL_M = 488.0


class TelemetryMixin:
    def build(self, msg_id: int, now_s: float):
        """The message with id ``msg_id`` for vehicle time ``now_s`` (None: not one it has)."""
        b = self._builders.get(msg_id)
        return b(self, now_s) if b else None

    def _ms(self, now_s: float) -> int:
        return int(now_s * 1000.0) & 0xFFFFFFFF

    def global_of(self, x: float, y: float, z: float) -> tuple[int, int, int]:
        """(lat degE7, lon degE7, alt mm AMSL) of a local NED point (flat earth around the reference)."""
        lat = REF_LAT_DEG + math.degrees(x / EARTH_RADIUS_M)
        lon = REF_LON_DEG + math.degrees(y / (EARTH_RADIUS_M * math.cos(math.radians(REF_LAT_DEG))))
        return round(lat * 1e7), round(lon * 1e7), round((REF_ALT_AMSL_M - z) * 1000)

    def local_of(self, lat_e7: int, lon_e7: int) -> tuple[float, float]:
        """(x, y) local NED of a latitude/longitude: the inverse of ``global_of``."""
        x = math.radians(lat_e7 / 1e7 - REF_LAT_DEG) * EARTH_RADIUS_M
        y = math.radians(lon_e7 / 1e7 - REF_LON_DEG) * EARTH_RADIUS_M * math.cos(math.radians(REF_LAT_DEG))
        return x, y

    def heartbeat(self, now_s: float = 0.0):
        base, custom = self.fl.encode(self.mode, self.armed)
        # as PX4's HEARTBEAT stream (mavlink/streams/HEARTBEAT.hpp): CRITICAL while armed in a failsafe
        status = (mavlink.MAV_STATE_STANDBY if not self.armed
                  else mavlink.MAV_STATE_CRITICAL if self.failsafe_active else mavlink.MAV_STATE_ACTIVE)
        return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, self.fl.autopilot, base, custom,
                                                 status, 3)

    def _sys_status(self, now_s):
        mv = int(14800 + 2000 * self.battery_pct / 100.0)
        fence = mavlink.MAV_SYS_STATUS_GEOFENCE
        present, enabled, healthy = self.geofence_status_bits()
        return mavlink.MAVLink_sys_status_message(SENSORS | (fence if present else 0),
                                                  SENSORS | (fence if enabled else 0),
                                                  SENSORS | (fence if healthy else 0), 200, mv,
                                                  1500 if self.armed else 50, int(self.battery_pct),
                                                  0, 0, 0, 0, 0, 0)

    def _extended_sys_state(self, now_s):
        return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, self.landed_state())

    def _global_position_int(self, now_s):
        x, y, z = self.kin.pos
        lat, lon, alt = self.global_of(x, y, z)
        vx, vy, vz = (round(v * 100) for v in self.kin.vel)
        hdg = round(math.degrees(self.yaw_rad) % 360 * 100) % 36000
        return mavlink.MAVLink_global_position_int_message(
            self._ms(now_s), lat, lon, alt, round((self.home[2] - z) * 1000), vx, vy, vz, hdg)

    def _local_position_ned(self, now_s):
        x, y, z = self.kin.pos
        vx, vy, vz = self.kin.vel
        return mavlink.MAVLink_local_position_ned_message(self._ms(now_s), x, y, z, vx, vy, vz)

    def _attitude(self, now_s):
        roll, pitch = self.kin.attitude(self.yaw_rad)
        yaw = math.atan2(math.sin(self.yaw_rad), math.cos(self.yaw_rad))
        return mavlink.MAVLink_attitude_message(self._ms(now_s), roll, pitch, yaw, 0.0, 0.0, 0.0)

    def _home_position(self, now_s):
        lat, lon, alt = self.global_of(*self.home)
        return mavlink.MAVLink_home_position_message(lat, lon, alt, self.home[0], self.home[1], self.home[2],
                                                     list(FULL_ATTITUDE_Q), 0.0, 0.0, 0.0, int(now_s * 1e6))

    def _battery_status(self, now_s):
        cell_mv = int(3700 + 500 * self.battery_pct / 100.0)
        return mavlink.MAVLink_battery_status_message(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 2500,
            [cell_mv] * 4 + [65535] * 6, 1500 if self.armed else 50,
            int(5000 * (100 - self.battery_pct) / 100), -1, int(self.battery_pct), 0,
            mavlink.MAV_BATTERY_CHARGE_STATE_OK)

    def _gps_raw_int(self, now_s):
        lat, lon, alt = self.global_of(*self.kin.pos)
        speed = round(math.hypot(self.kin.vel[0], self.kin.vel[1]) * 100)
        return mavlink.MAVLink_gps_raw_int_message(int(now_s * 1e6), mavlink.GPS_FIX_TYPE_3D_FIX, lat, lon, alt,
                                                   80, 120, speed, 65535, 14)

    def _system_time(self, now_s):
        return mavlink.MAVLink_system_time_message(int((self.boot_unix_s + now_s) * 1e6), self._ms(now_s))

    def autopilot_version(self, now_s: float = 0.0):
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT)
        caps |= (mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE if self.fl.is_px4
                 else mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
        major, minor, patch = self.fl.version
        sw = (major << 24) | (minor << 16) | (patch << 8) | 255  # 255: FIRMWARE_VERSION_TYPE_OFFICIAL
        uid = 0x7475_6176_0000_0000 | self.cfg.sysid  # "tuav" + sysid: stable per vehicle
        return mavlink.MAVLink_autopilot_version_message(
            caps, sw, sw, 0, 1, [0] * 8, [0] * 8, [0] * 8, 0x7475, 0x0001, uid, [0] * 18)

    def _gps_global_origin(self, now_s):
        """The EKF origin: the reference point, local NED (0, 0, 0)."""
        lat, lon, alt = self.global_of(0.0, 0.0, 0.0)
        return mavlink.MAVLink_gps_global_origin_message(lat, lon, alt, int(now_s * 1e6))

    def _message_heartbeat(self, now_s):
        return self.heartbeat(now_s)

    _builders: ClassVar[dict[int, Callable]] = {
        mavlink.MAVLINK_MSG_ID_HEARTBEAT: _message_heartbeat,
        mavlink.MAVLINK_MSG_ID_SYS_STATUS: _sys_status,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _extended_sys_state,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position_int,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _local_position_ned,
        mavlink.MAVLINK_MSG_ID_ATTITUDE: _attitude,
        mavlink.MAVLINK_MSG_ID_HOME_POSITION: _home_position,
        mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: _battery_status,
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: _gps_raw_int,
        mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: _system_time,
        mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: autopilot_version,
        mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: _gps_global_origin,
    }
