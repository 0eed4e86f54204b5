"""Pose estimation: an extended Kalman filter (filterpy) fusing wheel odometry, compass and GPS.

State x = [p_x, p_y, psi, v]: planar position [m], heading [rad] (CCW from +x), forward speed [m/s].

    predict (every cycle, dt):  p_x += v cos(psi) dt,  p_y += v sin(psi) dt,  psi += omega dt
                                omega = yaw rate from the wheel encoders (an input), v a random walk
    odometry (every cycle):     z = r * mean(wheel speeds)        H = [0 0 0 1]
    compass (every cycle):      z = psi (residual wrapped to (-pi, pi])
    GPS (5 Hz):                 z = (p_x, p_y)

Each measurement is gated by its Mahalanobis distance d^2 = y^T S^-1 y against the chi-square
quantile GATE_P of its dimension: a GPS jump or a compass spike is counted and dropped, not
fused. Without GPS the filter only predicts and the position covariance grows.

Skid steering scrubs: the encoder yaw rate r (w_R - w_L) / track overstates the true rate by a
factor of about SKID_FACTOR, which the prediction divides out; the compass corrects the rest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Final

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from numpy.typing import NDArray

GATE_P: Final[float] = 0.999
"""Measurement gate: accept d^2 below the chi-square quantile of this probability."""
CHI2_999: Final[dict[int, float]] = {1: 10.828, 2: 13.816}
"""chi-square quantiles at 0.999 for 1 and 2 degrees of freedom."""


def wrap(angle: float) -> float:
    """Angle wrapped to (-pi, pi]."""
    a = math.fmod(angle + math.pi, 2 * math.pi)
    if a <= 0:
        a += 2 * math.pi
    return a - math.pi


@dataclass(frozen=True)
class EstimatorParams:
    """Noise model of the filter (1-sigma)."""

    wheel_radius: float = 0.11
    """Wheel radius [m] (Pioneer 3-AT)."""
    track: float = 0.394
    """Distance between left and right wheel centres [m]."""
    skid_factor: float = 1.5
    """Encoder yaw rate / true yaw rate of the skid-steer base [-]."""
    gps_sigma: float = 0.05
    """GPS horizontal noise [m] (firmware_sim.sensors.SensorNoise.gps_xy)."""
    compass_sigma: float = math.radians(2.0)
    """Compass noise [rad]."""
    odometry_sigma: float = 0.05
    """Encoder speed noise, after averaging four wheels and wheel slip [m/s]."""
    accel_sigma: float = 2.0
    """Process noise of v: acceleration [m/s^2]."""
    yaw_rate_sigma: float = 0.5
    """Process noise of psi: yaw-rate error of the odometry [rad/s]."""
    slip_sigma: float = 0.2
    """Process noise of position: lateral slip and speed error of a skid-steer base [m/s]."""


@dataclass
class GateCounts:
    gps_accepted: int = 0
    gps_rejected: int = 0
    compass_accepted: int = 0
    compass_rejected: int = 0
    odometry_rejected: int = 0


@dataclass
class PoseEstimator:
    """The EKF of the module docstring; ``dt`` is passed in, the filter has no clock of its own."""

    params: EstimatorParams = field(default_factory=EstimatorParams)
    counts: GateCounts = field(default_factory=GateCounts)

    def __post_init__(self) -> None:
        self.ekf = ExtendedKalmanFilter(dim_x=4, dim_z=2)
        self.initialised = False

    def reset(
        self, x: float, y: float, psi: float, position_sigma: float = 1.0, heading_sigma: float = 0.5
    ) -> None:
        """Start at a pose with the given uncertainty (e.g. the first GPS fix and compass reading)."""
        self.ekf.x = np.array([x, y, wrap(psi), 0.0])
        self.ekf.P = np.diag([position_sigma**2, position_sigma**2, heading_sigma**2, 0.5**2])
        self.initialised = True

    @property
    def x(self) -> NDArray[np.float64]:
        """[p_x, p_y, psi, v]."""
        return self.ekf.x

    @property
    def P(self) -> NDArray[np.float64]:  # noqa: N802 - the Kalman filter's usual name
        return self.ekf.P

    def predict(self, dt: float, wheel_speeds: NDArray[np.float64] | None) -> None:
        """Advance dt [s]; ``wheel_speeds`` (FL, FR, RL, RR) [rad/s] give the yaw rate (None: 0)."""
        p = self.params
        x = self.ekf.x
        omega = 0.0
        if wheel_speeds is not None:
            w = np.asarray(wheel_speeds, dtype=np.float64)
            left, right = (w[0] + w[2]) / 2, (w[1] + w[3]) / 2
            omega = p.wheel_radius * (right - left) / p.track / p.skid_factor
        c, s = math.cos(x[2]), math.sin(x[2])
        f = np.eye(4)
        f[0, 2], f[0, 3] = -x[3] * s * dt, c * dt
        f[1, 2], f[1, 3] = x[3] * c * dt, s * dt
        self.ekf.x = np.array([x[0] + x[3] * c * dt, x[1] + x[3] * s * dt, wrap(x[2] + omega * dt), x[3]])
        q = np.diag(
            [(p.slip_sigma * dt) ** 2] * 2 + [(p.yaw_rate_sigma * dt) ** 2, (p.accel_sigma * dt) ** 2]
        )
        self.ekf.P = f @ self.ekf.P @ f.T + q

    def _update(
        self, z: NDArray[np.float64], h: NDArray[np.float64], r: NDArray[np.float64], angle: int | None
    ) -> bool:
        """Gated linear update with measurement matrix h; ``angle`` = index of a wrapped component."""
        ekf = self.ekf
        y = z - h @ ekf.x
        if angle is not None:
            y[angle] = wrap(float(y[angle]))
        s = h @ ekf.P @ h.T + r
        d2 = float(y @ np.linalg.solve(s, y))
        if d2 > CHI2_999[len(z)]:
            return False

        def residual(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
            d = a - b
            if angle is not None:
                d[angle] = wrap(float(d[angle]))
            return d

        ekf.update(z, lambda _x: h, lambda xx: h @ xx, R=r, residual=residual)
        ekf.x[2] = wrap(float(ekf.x[2]))
        return True

    def update_gps(self, x: float, y: float) -> bool:
        """Fuse a GPS fix [m]; False if gated out."""
        h = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
        ok = self._update(np.array([x, y]), h, np.eye(2) * self.params.gps_sigma**2, None)
        if ok:
            self.counts.gps_accepted += 1
        else:
            self.counts.gps_rejected += 1
        return ok

    def update_compass(self, psi: float) -> bool:
        """Fuse a compass heading [rad]; False if gated out."""
        h = np.array([[0, 0, 1.0, 0]])
        ok = self._update(np.array([psi]), h, np.array([[self.params.compass_sigma**2]]), 0)
        if ok:
            self.counts.compass_accepted += 1
        else:
            self.counts.compass_rejected += 1
        return ok

    def update_odometry(self, wheel_speeds: NDArray[np.float64]) -> bool:
        """Fuse the forward speed r * mean(wheel speeds) [m/s]."""
        v = self.params.wheel_radius * float(np.mean(wheel_speeds))
        h = np.array([[0, 0, 0, 1.0]])
        ok = self._update(np.array([v]), h, np.array([[self.params.odometry_sigma**2]]), None)
        if not ok:
            self.counts.odometry_rejected += 1
        return ok

    def position_sigma(self) -> float:
        """sqrt of the largest eigenvalue of the position covariance [m]."""
        return float(math.sqrt(max(np.linalg.eigvalsh(self.ekf.P[:2, :2]))))
