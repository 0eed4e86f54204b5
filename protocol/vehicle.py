"""The vehicle and its sensors as both sides of the bus know them, declared once.

The onboard controller (odometry, sensor normalisation), the simulated rover (plant, URDF,
sensor models) and training read these figures; the simulator's physical parameters that the
robot never needs (masses, friction) live in :mod:`econav.firmware_sim.rover`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final


@dataclass(frozen=True)
class VehicleSpec:
    """Dimensions of a Pioneer 3-AT class skid-steer rover (datasheet figures)."""

    body_length: float = 0.508
    """Overall length [m] (datasheet 50.8 cm)."""
    body_width: float = 0.497
    """Overall width over the wheels [m] (datasheet 49.7 cm)."""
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
    max_grade: float = 0.35
    """Steepest grade the rover is rated to climb, rise over run [-] (datasheet: 35 %)."""
    held_grade: float = 0.2
    """Steepest grade the battery planner's routes climb [-]: with ``held_cross_grade`` across
    it the ground under the rover is at most 0.25 steep, the steepest plane the simulated rover
    climbs near cruise speed (``python benchmarks/slope_hold.py``: 0.57 m/s up 0.25 against
    0.63 up 0.10; 0.45 up 0.30; it slides back down 0.35, the rating)."""
    held_cross_grade: float = 0.15
    """Steepest grade across its heading on which the simulated rover holds its line [-]
    (``python benchmarks/slope_hold.py``, 4 s across a plane: slid 0.04 m downhill at 0.15,
    0.83 m at 0.20, 4.6 m at 0.25). The battery planner's routes cross no steeper slope."""

    @property
    def footprint_radius(self) -> float:
        """Circumscribed radius of the body's footprint [m]: the planner grows obstacles by it."""
        return math.hypot(self.body_length / 2, self.body_width / 2)


VEHICLE: Final[VehicleSpec] = VehicleSpec()
"""The rover econav drives."""

MAX_GROUND_SPEED: Final[float] = 1.5
"""Fastest the rover can move over the ground [m/s]: twice its top speed on the level
(6.4 rad/s x 0.11 m = 0.70 m/s), above the 0.90 m/s measured rolling down the rocky world's
37 % slopes. The controller never counts distance faster than this, whatever its inputs say."""


@dataclass(frozen=True)
class PackSpec:
    """The battery pack and the motor driver's electrical limits, as DRIVER_STATE reports them."""

    max_voltage: float = 14.4
    """Highest bus voltage a 12 V sealed lead-acid pack shows [V] (its charging voltage, 2.4 V a
    cell): a DRIVER_STATE reporting more describes no pack on this rover."""
    current_sense_a: float = 20.0
    """Largest current the driver's current sense reports [A] (2 x the overcurrent trip; it
    saturates there): a DRIVER_STATE reporting more, fault or not, describes no driver here."""
    overcurrent_a: float = 10.0
    """Pack current above which the motor driver trips FaultOvercurrent [A]: 1.4 x the most the
    four motors draw within the plant's torque and speed limits (7.2 A at 2 N m and 6.4 rad/s
    each). A DRIVER_STATE reporting more without that fault contradicts itself."""


PACK: Final[PackSpec] = PackSpec()
"""The rover's pack and driver limits."""


@dataclass(frozen=True)
class RangeSensorSpec:
    """The two forward distance sensors (paper Sec. 3.1)."""

    range_min: float = 0.01
    """Shortest reading [m]: anything closer reads this."""
    range_max: float = 2.0
    """Longest reading [m]: nothing in range reads this."""
    poses: tuple[tuple[float, float, float, float], ...] = ((0.21, 0.12, 0.0, 0.0), (0.21, -0.12, 0.0, 0.0))
    """(x, y, z, yaw) of the left and right sensors in the chassis frame [m, rad]. Both sit on
    the chassis front face and look straight ahead, 0.24 m apart: anything at least 0.24 m wide
    dead ahead is seen by one of them; the bumper covers the rest of the body."""


RANGE_SENSORS: Final[RangeSensorSpec] = RangeSensorSpec()
"""The rover's distance sensors."""
