"""Angles: the one wrap of econav (estimator, controller, sensor models, tracker)."""

from __future__ import annotations

import math


def wrap(angle: float) -> float:
    """``angle`` [rad] wrapped to (-pi, pi]."""
    a = math.fmod(angle + math.pi, 2 * math.pi)
    if a <= 0:
        a += 2 * math.pi
    return a - math.pi
