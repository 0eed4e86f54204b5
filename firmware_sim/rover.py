"""Pioneer 3-AT parameters of the simulated rover (plant, URDF, planner and sensors read them).

The dimensions the robot also needs come from :data:`econav.protocol.vehicle.VEHICLE`; the rest
(masses, torque, friction) is the plant's alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from econav.protocol.vehicle import VEHICLE


@dataclass(frozen=True)
class RoverParams:
    """Physical parameters of a Pioneer 3-AT class skid-steer rover."""

    body_length: float = VEHICLE.body_length
    """Overall length [m] (datasheet 50.8 cm)."""
    body_width: float = VEHICLE.body_width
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
    wheel_radius: float = VEHICLE.wheel_radius
    """Wheel radius [m]."""
    wheel_width: float = VEHICLE.wheel_width
    """Tyre width [m]."""
    track: float = VEHICLE.track
    """Distance between left and right wheel centres [m]."""
    wheelbase: float = VEHICLE.wheelbase
    """Distance between front and rear axles [m]."""
    wheel_speed_limit: float = VEHICLE.wheel_speed_limit
    """Largest wheel angular speed the motor driver allows [rad/s]."""
    wheel_torque_limit: float = 2.0
    """Largest torque one wheel motor delivers [N m]. Driving onto it, the rover climbs its rated
    35 % grade at ~0.6 m/s; from a standstill on the slope it climbs 25 % and slides back on 35 %
    (traction-limited) and on 80 % (tests/test_plant.py)."""
    wheel_friction: float = 0.9
    """Tyre-ground Coulomb friction coefficient [-]."""
    wheel_axial_friction_scale: float = 0.5
    """Friction along the wheel axle relative to rolling direction [-] (PyBullet anisotropic
    friction). A tyre scrubs sideways far more easily than it grips in its rolling direction;
    with isotropic friction the 2 N m motors cannot skid-steer at all (measured yaw rate
    0.00 rad/s for every action on the desert, docs/design-notes.md). 0.5 spins ~90 deg/s in
    place and still climbs the rated 35 % grade; 0.35 or less cannot (tests/test_plant.py)."""
    max_grade: float = VEHICLE.max_grade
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
