"""The linear Kalman filter's steps and the Rauch-Tung-Striebel backward pass, on plain arrays.

Each function does filterpy's operations (``KalmanFilter.predict``, ``.update`` and
``.rts_smoother``, filterpy 1.4.5) in filterpy's order, so it gives filterpy's numbers bit for bit
(tests/test_kalman.py compares them where filterpy is installed). The controller once used
filterpy's classes; importing ``filterpy.kalman`` imports ``scipy.stats``: the controller's
modules imported in 3.2 s with it and 1.9 s without here, and ``import scipy.stats`` took 57 s
in the SocketCAN VM's emulated CPU, for filters whose every step was already these few lines.

    predict:  x = F x                      P = F P F' + Q
    update:   y = z - H x                  S = H (P H') + R            K = (P H') S^-1
              x = x + K y                  P = (I - K H) P (I - K H)' + K R K'
    RTS, k = n-2 .. 0:
              Pp = F[k+1] P[k] F[k+1]' + Q[k+1]         C = P[k] F[k+1]' Pp^-1
              x[k] += C (x[k+1] - F[k+1] x[k])

(filterpy's pass also smooths P[k]; the means never use it, and the smoother needs only them.)
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


class Gaussian(NamedTuple):
    """A state estimate: mean x and covariance P."""

    x: Array
    P: Array


def predict(g: Gaussian, f: Array, q: Array) -> Gaussian:
    """The prior after the transition ``f`` with process noise ``q``."""
    return Gaussian(np.dot(f, g.x), np.dot(np.dot(f, g.P), f.T) + q)


def update(g: Gaussian, z: Array, h: Array, r: Array) -> Gaussian:
    """The posterior after the measurement ``z`` = ``h`` x + noise of covariance ``r`` (Joseph form)."""
    y = z - np.dot(h, g.x)
    pht = np.dot(g.P, h.T)
    k = np.dot(pht, np.linalg.inv(np.dot(h, pht) + r))
    i_kh = np.eye(len(g.x)) - np.dot(k, h)
    return Gaussian(g.x + np.dot(k, y), np.dot(np.dot(i_kh, g.P), i_kh.T) + np.dot(np.dot(k, r), k.T))


def rts_smooth(xs: Array, ps: Array, fs: Array, qs: Array) -> Array:
    """Smoothed means of the filtered ``xs`` (n, d) with covariances ``ps`` (n, d, d); ``fs[k]``
    and ``qs[k]`` take step k-1 to step k (the first of each is not used)."""
    if not len(xs) == len(ps) == len(fs) == len(qs):
        raise ValueError(f"rts_smooth: {len(xs)} means, {len(ps)} covariances, {len(fs)} F, {len(qs)} Q")
    x = xs.copy()
    for k in range(len(xs) - 2, -1, -1):
        pp = np.dot(np.dot(fs[k + 1], ps[k]), fs[k + 1].T) + qs[k + 1]
        c = np.dot(np.dot(ps[k], fs[k + 1].T), np.linalg.inv(pp))
        x[k] += np.dot(c, x[k + 1] - np.dot(fs[k + 1], x[k]))
    return x
