"""ECEM energy model (paper Eqs 6-10), the one implementation used everywhere.

For consecutive path points P_n = (x_n, y_n, z_n) and P_{n+1}:

    D    = sqrt(dx^2 + dy^2 + dz^2)                      (Eq 6)  [m]
    beta = atan(dz / sqrt(dx^2 + dy^2))                  (Eq 10) [rad]
    E    = D * E_us   if z_{n+1} >= z_n  (uphill/level)   (Eq 7)  [u = J]
    E    = D * E_ds   if z_{n+1} <  z_n  (downhill)
    E_us = |beta| / (pi/4) * eta_us                      (Eq 8)  [u/m]
    E_ds = (1 - |beta| / (pi/4)) * eta_ds                (Eq 9)  [u/m]

with eta_us = 25 u/m and eta_ds = 0.25 u/m.

Edges of the literal model, kept on purpose and tested:

* Level ground costs exactly 0 (beta = 0 on the uphill branch), while the gentlest descent
  costs almost eta_ds per metre. The model is discontinuous at beta = 0.
* A descent steeper than 45 degrees makes (1 - |beta|/(pi/4)) negative, i.e. negative energy.
  The rover can neither drive such a slope nor recover energy from it, so by default the
  downhill rate is clamped at 0 (``steep_descent="clamp"``); ``steep_descent="error"`` refuses
  such a path with :class:`SteepDescentError` instead.
* A vertical segment (dx = dy = 0, dz != 0) has |beta| = pi/2; a zero-length segment costs 0.

An optional rolling-resistance variant adds ``base_per_m * D`` to every segment so that level
ground is not free. It is never the default: the paper's model is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from econav.errors import SteepDescentError

ETA_US: float = 25.0
"""Uphill energy rate eta_us [u/m] (paper, Sec. 2.5)."""
ETA_DS: float = 0.25
"""Downhill energy rate eta_ds [u/m] (paper, Sec. 2.5)."""
BETA_REF: float = math.pi / 4
"""Slope at which the uphill rate reaches eta_us [rad] (Eqs 8, 9)."""

SteepDescent = Literal["clamp", "error"]


@dataclass(frozen=True)
class EcemParams:
    """Parameters of the ECEM model."""

    eta_us: float = ETA_US
    """Uphill rate [u/m] at beta = 45 degrees."""
    eta_ds: float = ETA_DS
    """Downhill rate [u/m] on (nearly) level descents."""
    base_per_m: float = 0.0
    """Rolling-resistance variant: extra cost per metre of any segment [u/m]. 0 = the paper's model."""
    steep_descent: SteepDescent = "clamp"
    """What a descent steeper than 45 degrees costs: "clamp" = 0 u/m, "error" = refuse."""


PAPER = EcemParams()
"""The paper's model: eta_us = 25, eta_ds = 0.25, no base term, steep descents clamped."""


@dataclass(frozen=True)
class SegmentEnergy:
    """Per-segment quantities of a path of N points (arrays of length N - 1)."""

    length: NDArray[np.float64]
    """D, 3-D segment length [m] (Eq 6)."""
    slope: NDArray[np.float64]
    """beta, signed slope angle [rad], positive uphill (Eq 10)."""
    energy: NDArray[np.float64]
    """E, segment energy [u] (Eqs 7-9)."""

    @property
    def total_energy(self) -> float:
        """Path energy: the sum of the segment energies [u]."""
        return float(self.energy.sum())

    @property
    def total_length(self) -> float:
        """Path length: the sum of the 3-D segment lengths [m]."""
        return float(self.length.sum())


def segment_energies(points: ArrayLike, params: EcemParams = PAPER) -> SegmentEnergy:
    """ECEM quantities of every segment of a path.

    Args:
        points: (N, 3) array of x, y, z [m]; N >= 1 (one point gives empty arrays).
        params: model parameters.

    Raises:
        ValueError: ``points`` is not (N, 3) or holds non-finite values.
        SteepDescentError: a descent is steeper than 45 degrees and
            ``params.steep_descent == "error"``.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("points must be finite (no NaN or inf)")
    d = np.diff(p, axis=0)
    length, slope, energy = energy_from_deltas(np.hypot(d[:, 0], d[:, 1]), d[:, 2], params)
    return SegmentEnergy(length=length, slope=slope, energy=energy)


def energy_from_deltas(
    planar: NDArray[np.float64], dz: NDArray[np.float64], params: EcemParams = PAPER
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Eqs 6-10 on arrays of segment displacements: returns (D [m], beta [rad], E [u]).

    Args:
        planar: horizontal segment lengths sqrt(dx^2 + dy^2) [m], >= 0.
        dz: height changes z_{n+1} - z_n [m].
        params: model parameters.
    """
    length = np.sqrt(planar**2 + dz**2)  # Eq 6
    slope = np.arctan2(dz, planar)  # Eq 10; arctan2 handles planar = 0 (vertical: +-pi/2)
    ratio = np.abs(slope) / BETA_REF
    uphill = dz >= 0.0
    if params.steep_descent == "error":
        steep = ~uphill & (ratio > 1.0)
        if np.any(steep):
            i = int(np.flatnonzero(steep)[0])
            raise SteepDescentError(
                f"segment {i} descends at {math.degrees(abs(slope[i])):.1f} deg, steeper than "
                "45 deg: the ECEM downhill rate would be negative"
            )
    rate_us = ratio * params.eta_us  # Eq 8
    rate_ds = np.maximum(1.0 - ratio, 0.0) * params.eta_ds  # Eq 9, clamped at 0 beyond 45 deg
    energy = length * (np.where(uphill, rate_us, rate_ds) + params.base_per_m)  # Eq 7
    return length, slope, energy


def segment_energy(p0: ArrayLike, p1: ArrayLike, params: EcemParams = PAPER) -> float:
    """ECEM energy [u] of the single segment p0 -> p1 (each x, y, z in metres)."""
    return segment_energies(np.stack([np.asarray(p0, float), np.asarray(p1, float)]), params).total_energy


def path_energy(points: ArrayLike, params: EcemParams = PAPER) -> float:
    """Total ECEM energy [u] of a path given as (N, 3) points [m]."""
    return segment_energies(points, params).total_energy
