"""Pioneer 3-AT parameters, declared once (plant, URDF, planner and sensors read them)."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class RoverParams:
    """Physical parameters of a Pioneer 3-AT class skid-steer rover."""

    body_length: float = 0.508
    """Overall length [m] (datasheet 50.8 cm)."""
    body_width: float = 0.497
    """Overall width over the wheels [m] (datasheet 49.7 cm)."""
    chassis_length: float = 0.42
    """Chassis box length [m]."""
    chassis_width: float = 0.28
    """Chassis box width between the wheels [m]."""
    chassis_height: float = 0.18
    """Chassis box height [m]."""
    ground_clearance: float = 0.08
    """Chassis underside above flat ground [m]."""
    mass: float = 12.0
    """Total mass [kg] (chassis plus four wheels)."""
    wheel_mass: float = 0.5
    """Mass of one wheel [kg]."""
    wheel_radius: float = 0.11
    """Wheel radius [m]."""
    wheel_width: float = 0.095
    """Tyre width [m]."""
    track: float = 0.394
    """Distance between left and right wheel centres [m]."""
    wheelbase: float = 0.268
    """Distance between front and rear axles [m]."""
    wheel_speed_limit: float = 6.4
    """Largest wheel angular speed the motor driver allows [rad/s]."""
    wheel_torque_limit: float = 2.0
    """Largest torque one wheel motor delivers [N m]. From a standstill the rover climbs its rated
    35 % grade at ~0.35 m/s with ~50 % wheel slip and slides back on 50 % (tests/test_plant.py)."""
    wheel_friction: float = 0.9
    """Tyre-ground Coulomb friction coefficient [-]."""
    wheel_axial_friction_scale: float = 0.5
    """Friction along the wheel axle relative to rolling direction [-] (PyBullet anisotropic
    friction). A tyre scrubs sideways far more easily than it grips in its rolling direction;
    with isotropic friction the 2 N m motors cannot skid-steer at all (measured yaw rate
    0.00 rad/s for every action on the desert, docs/design-notes.md). 0.5 spins ~90 deg/s in
    place and still climbs the rated 35 % grade; 0.35 or less cannot (tests/test_plant.py)."""
    max_grade: float = 0.35
    """Steepest grade the rover is rated to climb (rise over run) [-]."""

    @property
    def chassis_mass(self) -> float:
        """Chassis mass [kg]."""
        return self.mass - 4 * self.wheel_mass

    @property
    def axle_to_chassis_centre(self) -> float:
        """Height of the chassis box centre above the wheel axles [m]."""
        return self.ground_clearance + self.chassis_height / 2 - self.wheel_radius

    @property
    def radius(self) -> float:
        """Circumscribed footprint radius [m]: obstacles are inflated by this for planning."""
        return math.hypot(self.body_length / 2, self.body_width / 2)

    @property
    def max_slope(self) -> float:
        """max_grade as an angle [rad]."""
        return math.atan(self.max_grade)


PIONEER_3AT = RoverParams()
