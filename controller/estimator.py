"""Pose estimation: an extended Kalman filter fusing wheel odometry, compass and GPS.

State x = [p_x, p_y, psi, v, omega]: planar position [m], heading [rad] (CCW from +x), forward
speed [m/s], yaw rate [rad/s].

    predict (every cycle, dt):  p_x += v cos(psi) dt,  p_y += v sin(psi) dt,  psi += omega dt
                                v and omega random walks
    odometry (every cycle):     z = (r mean(wheel speeds), r (w_R - w_L) / track / skid_factor)
    compass (every cycle):      z = psi (residual wrapped to (-pi, pi])
    GPS (5 Hz):                 z = (p_x, p_y)

Each measurement is gated by its Mahalanobis distance d^2 = y^T S^-1 y against the chi-square
quantile GATE_P of its dimension: a GPS jump or a compass spike is counted and dropped, not
fused. Without GPS the filter only predicts and the position covariance grows.

Skid steering scrubs, and not linearly: the encoder yaw rate r (w_R - w_L) / track overstates
the plant's true rate about 2x spinning in place and 7x on a slow turn. So the encoder yaw rate
is only a loose measurement of omega (yaw_odometry_sigma), and the compass, fused every cycle,
sets the rate. A first version used the encoder rate as the prediction's input and read the
heading 2x worse than the raw compass in SIL (0.071 vs 0.035 rad RMSE).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Final

import numpy as np
from numpy.typing import NDArray
from scipy import linalg

from econav.controller.angles import wrap
from econav.protocol.vehicle import VEHICLE

GATE_P: Final[float] = 0.999
"""Measurement gate: accept d^2 below the chi-square quantile of this probability."""
CHI2_999: Final[dict[int, float]] = {1: 10.828, 2: 13.816}
"""chi-square quantiles at 0.999 for 1 and 2 degrees of freedom."""
_H_GPS: Final = np.array([[1.0, 0, 0, 0, 0], [0, 1.0, 0, 0, 0]])
_H_COMPASS: Final = np.array([[0, 0, 1.0, 0, 0]])
_H_ODOMETRY: Final = np.array([[0, 0, 0, 1.0, 0], [0, 0, 0, 0, 1.0]])
"""Measurement matrices: each picks state entries."""
_EYE: Final = np.eye(5)


@dataclass(frozen=True)
class EstimatorParams:
    """Noise model of the filter (1-sigma)."""

    wheel_radius: float = VEHICLE.wheel_radius
    """Wheel radius [m]."""
    track: float = VEHICLE.track
    """Distance between left and right wheel centres [m]."""
    skid_factor: float = 2.0
    """Encoder yaw rate / true yaw rate of the skid-steer base spinning in place [-]."""
    gps_sigma: float = 0.05
    """GPS horizontal noise [m] (firmware_sim.sensors.SensorNoise.gps_xy)."""
    compass_sigma: float = math.radians(2.0)
    """Compass noise [rad]."""
    odometry_sigma: float = 0.05
    """Encoder speed noise, after averaging four wheels and wheel slip [m/s]."""
    accel_sigma: float = 2.0
    """Process noise of v: acceleration [m/s^2]."""
    yaw_accel_sigma: float = 8.0
    """Process noise of omega: yaw acceleration [rad/s^2] (a spin starts within ~0.2 s)."""
    yaw_odometry_sigma: float = 0.8
    """Noise of the encoder yaw rate as a measurement of omega [rad/s] (mostly the skid error)."""
    slip_sigma: float = 0.3
    """Process noise of position: lateral slip and speed error of a skid-steer base [m/s] (SIL
    position RMSE vs truth: 0.107 m at 0.1, 0.053 at 0.2, 0.045 at 0.3; raw GPS 0.105)."""
    gps_reset_after: int = 5
    """Consecutive gated-out GPS fixes (1 s at 5 Hz) after which the next one, if they agree
    (gps_reset_spread), widens the position covariance and is fused. Gate lock-out: once the
    estimate is further off than the gate allows (wheel slip the odometry did not see), a
    filter that trusts its prediction refuses every later fix. On
    the forest drive over CAN the estimate fell 0.7 m behind on a climb and refused the last 39
    fixes (position RMSE 0.315 m against the raw GPS's 0.099 m)."""
    gps_reset_spread: float = 0.3
    """Largest distance of a refused fix's innovation from their mean that still counts as a
    drift of the estimate [m]: the innovations of a drift move by ~0.2 m over 1 s, plus noise;
    fixes jumping about (multipath) spread wider and stay refused."""


@dataclass
class GateCounts:
    gps_accepted: int = 0
    gps_rejected: int = 0
    compass_accepted: int = 0
    compass_rejected: int = 0
    odometry_rejected: int = 0
    gps_resets: int = 0
    """Gate lock-outs recovered (counted among the accepted fixes)."""


@dataclass
class PoseEstimator:
    """The EKF of the module docstring; ``dt`` is passed in, the filter has no clock of its own."""

    params: EstimatorParams = field(default_factory=EstimatorParams)
    counts: GateCounts = field(default_factory=GateCounts)

    def __post_init__(self) -> None:
        if self.params.gps_reset_after < 1:
            raise ValueError(f"gps_reset_after must be >= 1, got {self.params.gps_reset_after}")
        if not self.params.gps_reset_spread > 0:
            raise ValueError(f"gps_reset_spread must be > 0 m, got {self.params.gps_reset_spread}")
        self._x = np.zeros(5)
        """The state of the module docstring."""
        self._p = np.eye(5)
        """Its covariance."""
        self.initialised = False
        self._refused: deque[tuple[float, float]] = deque(maxlen=self.params.gps_reset_after + 1)
        """Innovations [m] of the GPS fixes refused in a row (the current one included)."""
        p = self.params
        self._r_gps = np.eye(2) * p.gps_sigma**2
        self._r_compass = np.array([[p.compass_sigma**2]])
        self._r_odometry = np.diag([p.odometry_sigma**2, p.yaw_odometry_sigma**2])
        self._f = np.eye(5)
        self._q_dt = math.nan
        self._q = np.zeros((5, 5))

    def reset(
        self, x: float, y: float, psi: float, position_sigma: float = 1.0, heading_sigma: float = 0.5
    ) -> None:
        """Start at a pose with the given uncertainty (e.g. the first GPS fix and compass reading)."""
        self._x = np.array([x, y, wrap(psi), 0.0, 0.0])
        self._p = np.diag([position_sigma**2, position_sigma**2, heading_sigma**2, 0.5**2, 0.5**2])
        self._refused.clear()
        self.initialised = True

    @property
    def x(self) -> NDArray[np.float64]:
        """[p_x, p_y, psi, v, omega]."""
        return self._x

    @property
    def P(self) -> NDArray[np.float64]:  # noqa: N802 - the Kalman filter's usual name
        return self._p

    def predict(self, dt: float) -> None:
        """Advance dt [s]."""
        x0, x1, psi, v, omega = self._x.tolist()
        c, s = math.cos(psi), math.sin(psi)
        f = self._f  # the identity but for the entries set here, which every call sets
        f[0, 2], f[0, 3] = -v * s * dt, c * dt
        f[1, 2], f[1, 3] = v * c * dt, s * dt
        f[2, 4] = dt
        self._x = np.array([x0 + v * c * dt, x1 + v * s * dt, wrap(psi + omega * dt), v, omega])
        self._p = f @ self._p @ f.T + self._process_noise(dt)

    def _process_noise(self, dt: float) -> NDArray[np.float64]:
        """Q for a step of dt [s] (kept for the last dt: nearly every step is one period)."""
        if dt != self._q_dt:
            p = self.params
            q_yaw = p.yaw_accel_sigma * dt
            self._q = np.diag(
                [(p.slip_sigma * dt) ** 2] * 2
                + [(0.5 * q_yaw * dt) ** 2, (p.accel_sigma * dt) ** 2, q_yaw**2]
            )
            self._q_dt = dt
        return self._q

    def _update(
        self, z: NDArray[np.float64], h: NDArray[np.float64], r: NDArray[np.float64], angle: int | None
    ) -> bool:
        """Gated linear update with measurement matrix h; ``angle`` = index of a wrapped component.

        The update is filterpy's ExtendedKalmanFilter.update (filterpy 1.4.5), operation for
        operation (so the same numbers: tests/test_kalman.py); the gate reuses its y and S:

            y = z - H x   (wrapped)         S = H (P H') + R        d^2 = y' S^-1 y
            K = (P H') S^-1                 x = x + K y
            P = (I - K H) P (I - K H)' + K R K'
        """
        x, p = self._x, self._p
        y = z - h @ x
        if angle is not None:
            y[angle] = wrap(float(y[angle]))
        pht = np.dot(p, h.T)
        s = np.dot(h, pht) + r  # = H P H' + R: H picks entries of P
        d2 = float(y @ np.linalg.solve(s, y))
        if d2 > CHI2_999[len(z)]:
            return False
        k = pht.dot(linalg.inv(s))
        x = x + np.dot(k, y)
        i_kh = _EYE - np.dot(k, h)
        self._p = np.dot(i_kh, p).dot(i_kh.T) + np.dot(k, r).dot(k.T)
        x[2] = wrap(float(x[2]))
        self._x = x
        return True

    def update_gps(self, x: float, y: float) -> bool:
        """Fuse a GPS fix [m]; False if gated out.

        Gate lock-out recovery: when the last ``gps_reset_after`` fixes were all refused and their
        innovations agree (spread at most ``gps_reset_spread``: the estimate has drifted, the
        fixes have not jumped about), the position covariance is widened to the innovation's
        size and this fix is fused, so the filter follows GPS again. A wrong reset (a steady
        multipath offset lasting over 1 s, which looks the same as a drift) is undone the same
        way once the good fixes are back, after another gps_reset_after of them."""
        h, r = _H_GPS, self._r_gps
        if self._update(np.array([x, y]), h, r, None):
            self.counts.gps_accepted += 1
            self._refused.clear()
            return True
        self._refused.append((x - float(self._x[0]), y - float(self._x[1])))
        innovations = np.array(self._refused)
        spread = float(np.max(np.linalg.norm(innovations - innovations.mean(axis=0), axis=1)))
        if len(self._refused) <= self.params.gps_reset_after or spread > self.params.gps_reset_spread:
            self.counts.gps_rejected += 1
            return False
        size = float(np.linalg.norm(innovations[-1])) ** 2 + self.params.gps_sigma**2
        self._p[:2, :] = 0.0
        self._p[:, :2] = 0.0
        self._p[0, 0] = self._p[1, 1] = size
        self._update(np.array([x, y]), h, r, None)  # d^2 < 1 now: fused
        self.counts.gps_accepted += 1
        self.counts.gps_resets += 1
        self._refused.clear()
        return True

    def update_compass(self, psi: float) -> bool:
        """Fuse a compass heading [rad]; False if gated out."""
        ok = self._update(np.array([psi]), _H_COMPASS, self._r_compass, 0)
        if ok:
            self.counts.compass_accepted += 1
        else:
            self.counts.compass_rejected += 1
        return ok

    def update_odometry(self, wheel_speeds: NDArray[np.float64]) -> bool:
        """Fuse the speed r * mean(wheel speeds) [m/s] and the encoder yaw rate [rad/s] (FL, FR, RL, RR)."""
        p = self.params
        w = np.asarray(wheel_speeds, dtype=np.float64)
        v = p.wheel_radius * (float(np.add.reduce(w)) / len(w))  # np.mean's sum, then its division
        ws = w.tolist()
        omega = p.wheel_radius * ((ws[1] + ws[3]) - (ws[0] + ws[2])) / 2 / p.track / p.skid_factor
        ok = self._update(np.array([v, omega]), _H_ODOMETRY, self._r_odometry, None)
        if not ok:
            self.counts.odometry_rejected += 1
        return ok

    def position_sigma(self) -> float:
        """sqrt of the largest eigenvalue of the position covariance [m]."""
        return float(math.sqrt(max(np.linalg.eigvalsh(self._p[:2, :2]))))
