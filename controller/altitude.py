"""The ECEM ledger of the estimated path: GPS altitude smoothed along the distance driven, with a
climb counted only once it is clear of the altitude noise.

ECEM (:mod:`econav.controller.energy`) charges ~31.8 u per metre of ascent and ~0.25 u per metre of
gentle descent, so the ledger is an estimator of total ascent, and rectified noise reads as
ascent: raw 5 Hz fixes (sigma 0.03 m) read 1.6 u/m of climbing on level ground. Two stages:

1. :class:`AltitudeSmoother`, a Kalman filter (:mod:`econav.controller.kalman`) on x = [z, g],
   altitude [m] and grade dz/ds [-], over the planar distance s [m] travelled by the pose EKF's
   estimate (its speed integrated over the cycles; GPS jitter of the estimated position would
   read as travel at rest) between fixes:

       predict over ds:  x = F x,  P = F P F' + Q,  F = [[1, ds], [0, 1]],
                         Q = q [[ds^3/3, ds^2/2], [ds^2/2, ds]]   (white grade change, PSD q)
       update:           z_gps, R = sigma_z^2 (gated at the chi-square 0.999 quantile)

   and a fixed-lag Rauch-Tung-Striebel pass over the last ``lag`` fixes, so each point the
   ledger uses is smoothed by the fixes on both sides of it. Standing still (ds = 0) adds no
   process noise: fixes at rest only average. A GPS gap becomes one long predict step.
2. :class:`ClimbLedger`, ECEM over the smoothed profile with a hysteresis climb counter (as a
   barometric altimeter counts ascent): a rise is charged once the altitude clears the lowest
   point since the last climb by ``climb_band``, and then all of it, over the distance it took;
   while climbing every new high is charged. Smaller wiggles are taken for noise. Descents of
   the smoothed profile are charged as ECEM charges them (they cost ~0.25 u/m whatever their
   size, so noise hardly changes them).

The parameters and what they measured are in :class:`AltitudeParams`.
"""

from __future__ import annotations

import copy
import math
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from econav.controller import kalman
from econav.controller.energy import PAPER, EcemParams, energy_from_deltas
from econav.controller.estimator import CHI2_999


@dataclass(frozen=True)
class AltitudeParams:
    """The altitude smoother and the climb counter, chosen by measurement.

    Replayed on 12 SIL runs (the EKF's travelled distance at each fix, the true altitude there
    plus fresh 0.03 m noise, 6 draws per run): estimated / true energy, mean over the desert
    runs (7: 4 worlds, 3 noise seeds, 10 % frame loss) and the rocky runs (5: 4 worlds), RMS of
    (ratio - 1) over all desert draws; level: synthetic 20 m drives at 0.66 m/s (the forward
    action), 12 seeds, mean (max). A level drive of the plant costs 0.124 u/m of true ECEM
    (micro-descents of the chassis at the 0.25 u/m downhill rate): that is the floor, not 0.

    | ledger                             | desert | desert RMS | rocky | level [u/m]   |
    |------------------------------------|--------|------------|-------|---------------|
    | before: 1 m steps, EMA 0.1 per fix | 0.63   | 0.38       | 0.45  | 0.213 (0.246) |
    | these defaults                     | 0.89   | 0.15       | 0.78  | 0.209 (0.252) |
    | no band (ECEM of the smoothed z)   | 1.51   | 0.67       | 1.00  | 1.005 (1.143) |
    | lag 0 (the filter alone)           | 1.68   | 0.93       | 1.19  | 1.172 (1.509) |
    | lag 2                              | 0.91   | 0.15       | 0.79  | 0.272 (0.479) |
    | lag 10                             | 0.87   | 0.16       | 0.78  | 0.209 (0.252) |
    | q 0.2                              | 0.85   | 0.18       | 0.72  | 0.148 (0.255) |
    | q 1                                | 0.93   | 0.13       | 0.81  | 0.347 (0.504) |
    | q 0.03, band 0.04                  | 0.87   | 0.15       | 0.71  | 0.230 (0.306) |
    | band 0.06                          | 0.93   | 0.12       | 0.79  | 0.305 (0.468) |
    | band 0.08                          | 0.85   | 0.18       | 0.73  | 0.159 (0.252) |

    Slower level drives read less: 0.169, 0.156, 0.114 u/m at 0.55, 0.33, 0.165 m/s (before:
    0.228, 0.249, 0.257). The defaults read no higher than before on level ground and ~10 % low
    on the desert. Closer on rough ground costs a level reading: band and q trade the climbs
    too small to tell from the noise against noise read as climbs. Noise-free altitude through
    these defaults reads 0.74 (desert) and 0.65 (rocky): the band skips small real climbs, and
    on real ground the noise makes up part of that. ECEM of the noise-free altitude at the fixes
    reads 0.99 and 0.89: the rocky world's true energy is partly in bumps shorter than the
    0.13 m between fixes.
    """

    gps_z_sigma: float = 0.03
    """GPS altitude noise [m] (firmware_sim.sensors.SensorNoise.gps_z)."""
    grade_psd: float = 0.5
    """q, power spectral density of the grade's change along the path [1/m]. The terrain's own,
    from the true paths, is ~0.005 (desert) and 0.01-0.05 (rocky, at 0.1-0.5 m); a smoother
    tuned to it flattens the bumps the band must then find, so this one follows faster and the
    band rejects the noise."""
    initial_grade_sigma: float = 0.3
    """Grade uncertainty at the first fix [-]."""
    lag: int = 5
    """Fixes each point waits for before it is final (1 s at 5 Hz); the ledger's energy includes
    the waiting ones, smoothed as far as the fixes so far allow."""
    climb_band: float = 0.07
    """Hysteresis of the climb counter [m]: ~4.5 sigma of the smoothed altitude's error (0.016 m
    against the true altitude at these settings)."""


@dataclass(frozen=True)
class SmoothedPoint:
    s: float
    """Planar distance travelled at the fix [m]."""
    z: float
    """Smoothed altitude [m]."""


class _Fix(NamedTuple):
    """One fix in the smoother's window."""

    state: NDArray[np.float64]
    """Filtered [z, g] after the fix."""
    cov: NDArray[np.float64]
    """Its covariance."""
    f: NDArray[np.float64]
    """Transition from the previous fix to this one."""
    q: NDArray[np.float64]
    """Process noise of that transition."""
    s: float
    """Planar distance travelled at the fix [m]."""


def _ecem(planar: float, dz: float, params: EcemParams) -> float:
    """ECEM energy [u] of one segment of planar length ``planar`` [m] and height change ``dz`` [m]."""
    return float(energy_from_deltas(np.array([planar]), np.array([dz]), params)[2][0])


FIRST_FIX_AGREEMENT_M = 0.5
"""Two altitude fixes the smoother starts on must agree within this [m] (GPS altitude noise is a
few centimetres; the rover climbs at most 0.35 m per metre, a fix 0.2 s later)."""


class AltitudeSmoother:
    """The Kalman filter and fixed-lag smoother of the module docstring (stage 1)."""

    def __init__(self, params: AltitudeParams | None = None) -> None:
        self.params = params or AltitudeParams()
        if self.params.lag < 0:
            raise ValueError(f"lag must be >= 0, got {self.params.lag}")
        self._g = kalman.Gaussian(np.zeros(2), np.zeros((2, 2)))
        """The filter's estimate after the last fix (set by the first)."""
        self._h = np.array([[1.0, 0.0]])
        self._r = np.array([[self.params.gps_z_sigma**2]])
        self.rejected = 0
        """Fixes refused by the gate."""
        self._window: deque[_Fix] = deque(maxlen=self.params.lag + 1)
        """The last lag + 1 fixes."""
        self._pending: tuple[float, float] | None = None
        """The first fix (s, z), until the next one agrees with it."""

    def add(self, s: float, z: float) -> None:
        """A GPS altitude fix ``z`` [m] taken after travelling ``s`` [m] (never decreasing).

        The filter starts on the first two fixes that agree within FIRST_FIX_AGREEMENT_M: the
        gate cannot judge the fix it starts on, so one bad (or forged) first fix would otherwise
        set the altitude every later fix is judged against."""
        if not self._window:
            pending, self._pending = self._pending, (s, z)
            if pending is None or abs(z - pending[1]) > FIRST_FIX_AGREEMENT_M:
                return
            self._add(*pending)
        self._add(s, z)

    def _add(self, s: float, z: float) -> None:
        p = self.params
        if not self._window:
            g = kalman.Gaussian(np.array([z, 0.0]), np.diag([p.gps_z_sigma**2, p.initial_grade_sigma**2]))
            f, q = np.eye(2), np.zeros((2, 2))
        else:
            ds = max(s - self._window[-1].s, 0.0)
            f = np.array([[1.0, ds], [0.0, 1.0]])
            q = p.grade_psd * np.array([[ds**3 / 3, ds**2 / 2], [ds**2 / 2, ds]])
            g = kalman.predict(self._g, f, q)
            innovation = z - g.x[0]
            if innovation**2 / (g.P[0, 0] + self._r[0, 0]) <= CHI2_999[1]:
                g = kalman.update(g, np.array([z]), self._h, self._r)
            else:
                self.rejected += 1  # a missing measurement: the prior stands
        self._g = g
        self._window.append(_Fix(g.x.copy(), g.P.copy(), f, q, s))

    @property
    def full(self) -> bool:
        """The window holds lag + 1 fixes: its oldest point is final."""
        return len(self._window) == self.params.lag + 1

    def smoothed(self) -> list[SmoothedPoint]:
        """The window's points, oldest first, smoothed by every fix in it (RTS backward pass)."""
        if not self._window:
            return []
        w = self._window
        xs = kalman.rts_smooth(
            np.array([e.state for e in w]), np.array([e.cov for e in w]),
            np.array([e.f for e in w]), np.array([e.q for e in w]),
        )  # fmt: skip
        return [SmoothedPoint(e.s, float(xi[0])) for e, xi in zip(w, xs, strict=True)]


@dataclass
class ClimbLedger:
    """ECEM over a smoothed altitude profile with a hysteresis climb counter (stage 2)."""

    climb_band: float
    """A rise counts once it clears the low since the last climb by this much [m]."""
    ecem: EcemParams = PAPER
    energy: float = 0.0
    """ECEM energy so far [u]."""
    length: float = 0.0
    """3-D length of the smoothed path so far [m]."""
    _last: SmoothedPoint | None = None
    _climbing: bool = False
    _anchor_z: float = 0.0
    """The high since the climb started (climbing), else the low since it ended [m]."""
    _anchor_s: float = 0.0
    """Planar distance at the anchor [m]."""

    def add(self, p: SmoothedPoint) -> None:
        """The next point of the smoothed path."""
        last = self._last
        self._last = p
        if last is None:
            self._anchor_z, self._anchor_s = p.z, p.s
            return
        ds, dz = p.s - last.s, p.z - last.z
        self.length += math.hypot(ds, dz)
        rise, run = 0.0, 0.0
        if self._climbing:
            if p.z > self._anchor_z:  # a new high
                rise, run = p.z - self._anchor_z, p.s - self._anchor_s
                self._anchor_z, self._anchor_s = p.z, p.s
            elif p.z < self._anchor_z - self.climb_band:  # the climb is over
                self._climbing = False
                self._anchor_z, self._anchor_s = p.z, p.s
        elif p.z <= self._anchor_z:  # a new low (the latest, where a climb from it starts)
            self._anchor_z, self._anchor_s = p.z, p.s
        elif p.z > self._anchor_z + self.climb_band:  # a climb: all of it, from the low
            rise, run = p.z - self._anchor_z, p.s - self._anchor_s
            self._climbing = True
            self._anchor_z, self._anchor_s = p.z, p.s
        if rise > 0.0:
            self.energy += _ecem(run, rise, self.ecem)
        elif dz < 0.0:
            self.energy += _ecem(ds, dz, self.ecem)


class AltitudeLedger:
    """The estimated path's ECEM energy from the distance travelled and GPS altitude fixes.

    :attr:`energy` and :attr:`path_length` include the last ``lag`` fixes, smoothed as far as
    the fixes so far allow; each is final once ``lag`` more fixes have come.
    """

    def __init__(self, params: AltitudeParams | None = None, ecem: EcemParams = PAPER) -> None:
        self.params = params or AltitudeParams()
        self.smoother = AltitudeSmoother(self.params)
        self._final = ClimbLedger(self.params.climb_band, ecem)
        self.energy = 0.0
        """ECEM energy of the estimated path [u]."""
        self.path_length = 0.0
        """3-D length of the estimated path [m]."""

    @property
    def rejected(self) -> int:
        """Altitude fixes refused by the smoother's gate."""
        return self.smoother.rejected

    def add_fix(self, s: float, z: float) -> None:
        """A GPS altitude fix ``z`` [m] taken after travelling ``s`` [m] in the plane."""
        self.smoother.add(s, z)
        points = self.smoother.smoothed()
        if self.smoother.full:
            self._final.add(points[0])  # lag fixes after it: final
            points = points[1:]
        provisional = copy.copy(self._final)
        for p in points:
            provisional.add(p)
        self.energy, self.path_length = provisional.energy, provisional.length
