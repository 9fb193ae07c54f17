"""A point-mass multicopter: position and velocity in local NED, flown towards a position or
velocity target under speed and acceleration limits. It never teleports: every change of
position comes from a velocity, every change of velocity from a bounded acceleration.

Horizontal and vertical axes are limited separately, as PX4 (MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP/DN)
and ArduPilot (WPNAV_SPEED, WPNAV_SPEED_UP/DN) do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

GRAVITY_M_S2 = 9.80665
# Within this distance the approach is proportional (time constant 1/POSITION_GAIN), so the
# vehicle settles on the target instead of chattering around it at the braking speed.
POSITION_GAIN_PER_S = 1.5


@dataclass
class Limits:
    max_speed_xy_m_s: float = 8.0
    max_accel_xy_m_s2: float = 4.0
    max_speed_up_m_s: float = 3.0
    max_speed_down_m_s: float = 1.5
    max_accel_z_m_s2: float = 3.0


@dataclass
class Kinematics:
    """State (NED, metres, m/s) and one integration step. ``ground_z_m`` is the ground's z."""

    limits: Limits = field(default_factory=Limits)
    pos: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    vel: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    acc: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # last applied, for attitude
    ground_z_m: float = 0.0

    @property
    def on_ground(self) -> bool:
        return self.pos[2] >= self.ground_z_m - 0.05

    def hold_on_ground(self) -> None:
        """Motors off on the ground: nothing moves."""
        self.pos[2] = self.ground_z_m
        self.vel = [0.0, 0.0, 0.0]
        self.acc = [0.0, 0.0, 0.0]

    @staticmethod
    def _approach_speed(dist_m: float, v_along_m_s: float, v_max: float, a_max: float, dt_s: float) -> float:
        """The fastest speed V to take on this step from which the vehicle still brakes to rest at
        the target: (v + V)/2 dt + V^2/(2 a) = d, the discrete (trapezoid) form of sqrt(2 a d),
        which alone would overshoot by up to a step's travel."""
        d_eff = max(0.0, dist_m - max(v_along_m_s, 0.0) * dt_s / 2.0)
        brake = a_max * (math.sqrt(dt_s * dt_s / 4.0 + 2.0 * d_eff / a_max) - dt_s / 2.0)
        return min(v_max, brake, POSITION_GAIN_PER_S * dist_m)

    def step(self, dt_s: float, target_pos: list[float] | None, target_vel: list[float] | None = None,
             speed_scale: float = 1.0) -> None:
        """Advance ``dt_s`` towards ``target_pos`` (None: hold the velocity target, or stop).

        ``target_vel`` with a position target is a feed-forward; alone it is a velocity setpoint.
        ``speed_scale`` (<= 1) slows horizontal flight (e.g. a land descent keeps xy).
        """
        lim = self.limits
        vxy_max = lim.max_speed_xy_m_s * speed_scale
        # desired velocity
        if target_pos is not None:
            ex, ey = target_pos[0] - self.pos[0], target_pos[1] - self.pos[1]
            d_xy = math.hypot(ex, ey)
            v_along = (self.vel[0] * ex + self.vel[1] * ey) / d_xy if d_xy > 1e-9 else 0.0
            s = self._approach_speed(d_xy, v_along, vxy_max, lim.max_accel_xy_m_s2, dt_s)
            vdx, vdy = (ex / d_xy * s, ey / d_xy * s) if d_xy > 1e-9 else (0.0, 0.0)
            ez = target_pos[2] - self.pos[2]
            vz_max = lim.max_speed_down_m_s if ez > 0 else lim.max_speed_up_m_s
            vz_along = math.copysign(self.vel[2], ez) if ez else 0.0
            vdz = math.copysign(self._approach_speed(abs(ez), vz_along, vz_max, lim.max_accel_z_m_s2, dt_s), ez)
        elif target_vel is not None:
            vdx, vdy, vdz = target_vel
            sxy = math.hypot(vdx, vdy)
            if sxy > vxy_max:
                vdx, vdy = vdx / sxy * vxy_max, vdy / sxy * vxy_max
            vdz = max(-lim.max_speed_up_m_s, min(lim.max_speed_down_m_s, vdz))
        else:
            vdx = vdy = vdz = 0.0
        # bounded acceleration towards it
        ax, ay = (vdx - self.vel[0]) / dt_s, (vdy - self.vel[1]) / dt_s
        a_xy = math.hypot(ax, ay)
        if a_xy > lim.max_accel_xy_m_s2:
            ax, ay = ax / a_xy * lim.max_accel_xy_m_s2, ay / a_xy * lim.max_accel_xy_m_s2
        az = max(-lim.max_accel_z_m_s2, min(lim.max_accel_z_m_s2, (vdz - self.vel[2]) / dt_s))
        self._integrate(dt_s, (ax, ay, az))

    def fall(self, dt_s: float) -> None:
        """Motors off in the air (a forced disarm): free fall until the ground."""
        self._integrate(dt_s, (-self.vel[0] * 0.1, -self.vel[1] * 0.1, GRAVITY_M_S2))

    def _integrate(self, dt_s: float, a: tuple[float, float, float]) -> None:
        for i in range(3):
            v0 = self.vel[i]
            self.vel[i] = v0 + a[i] * dt_s
            self.pos[i] += 0.5 * (v0 + self.vel[i]) * dt_s  # trapezoid: exact for constant a
        self.acc = list(a)
        if self.pos[2] > self.ground_z_m:  # the ground stops it
            self.pos[2] = self.ground_z_m
            self.vel[2] = min(self.vel[2], 0.0)

    def attitude(self, yaw_rad: float) -> tuple[float, float]:
        """Roll and pitch (rad) a multicopter needs for the last horizontal acceleration."""
        an, ae = self.acc[0], self.acc[1]
        # body-frame forward/right accelerations
        ax_b = an * math.cos(yaw_rad) + ae * math.sin(yaw_rad)
        ay_b = -an * math.sin(yaw_rad) + ae * math.cos(yaw_rad)
        pitch = -math.atan2(ax_b, GRAVITY_M_S2)
        roll = math.atan2(ay_b, GRAVITY_M_S2)
        return roll, pitch
