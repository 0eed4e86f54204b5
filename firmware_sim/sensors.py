"""Sensor models of the simulated rover: ground truth plus Gaussian noise.

All noise parameters live in :class:`SensorNoise`; the random generator is passed in, so a
seeded run is repeatable. Rates are in :mod:`econav.protocol.timing`; callers decide when to sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from econav.controller.angles import wrap
from econav.firmware_sim.plant import RoverPlant, RoverTruth
from econav.protocol.vehicle import RANGE_SENSORS


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of the Gaussian sensor noise."""

    gps_xy: float = 0.05
    """GPS horizontal position noise, per axis [m] (RTK-class receiver)."""
    gps_z: float = 0.03
    """GPS altitude noise [m]."""
    compass: float = math.radians(2.0)
    """Compass heading noise [rad]."""
    range: float = 0.01
    """Distance-sensor noise [m]."""
    encoder: float = 0.02
    """Wheel speed measurement noise [rad/s]."""


NOISELESS = SensorNoise(0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class GpsFix:
    """One GPS fix."""

    x: float
    """East [m]."""
    y: float
    """North [m]."""
    z: float
    """Altitude [m]."""


class SensorSuite:
    """GPS, compass, two distance sensors, bumper and wheel encoders of one rover."""

    def __init__(self, plant: RoverPlant, noise: SensorNoise, rng: np.random.Generator) -> None:
        self.plant = plant
        self.noise = noise
        self.rng = rng

    def _truth(self, truth: RoverTruth | None) -> RoverTruth:
        return self.plant.truth() if truth is None else truth

    def gps(self, truth: RoverTruth | None = None) -> GpsFix:
        """A GPS fix of the chassis centre (``truth``: the plant state already read this step)."""
        p = self._truth(truth).position
        n = self.noise
        e = self.rng.normal(0.0, 1.0, 3) * np.array([n.gps_xy, n.gps_xy, n.gps_z])
        return GpsFix(float(p[0] + e[0]), float(p[1] + e[1]), float(p[2] + e[2]))

    def compass(self, truth: RoverTruth | None = None) -> float:
        """Heading [rad] in [-pi, pi)."""
        return wrap(self._truth(truth).yaw + float(self.rng.normal(0.0, self.noise.compass)))

    def ranges(self) -> NDArray[np.float64]:
        """Left and right distance readings [m], within the sensors' range (RANGE_SENSORS)."""
        r = self.plant.ranges() + self.rng.normal(0.0, self.noise.range, 2)
        return np.clip(r, RANGE_SENSORS.range_min, RANGE_SENSORS.range_max)

    def bumper(self) -> bool:
        """Touch sensor: the rover is in contact with an obstacle (noise-free switch)."""
        return self.plant.obstacle_contact()

    def encoders(self, truth: RoverTruth | None = None) -> NDArray[np.float64]:
        """Wheel speeds (FL, FR, RL, RR) [rad/s]."""
        return self._truth(truth).wheel_speeds + self.rng.normal(0.0, self.noise.encoder, 4)
