"""The action table (paper Eq 12), the one declaration used by training, export and the robot.

Wheel order is (FL, FR, RL, RR); values are wheel angular speeds [rad/s], positive = forward.
The extracted paper text lost the minus signs of the spin actions; the signs below follow
from "left turn" / "right turn" on a skid-steer base (left wheels backwards = turn left).
"""

from __future__ import annotations

from typing import Final

import numpy as np
from numpy.typing import NDArray

V_MAX: Final[float] = 6.0
"""v_max of Eq 12: wheel angular speed [rad/s] (0.11 m wheel -> ~0.66 m/s)."""

WHEEL_ORDER: Final[tuple[str, str, str, str]] = ("FL", "FR", "RL", "RR")

ACTION_NAMES: Final[tuple[str, ...]] = (
    "forward",
    "half_forward",
    "left_spin",
    "slow_left",
    "right_spin",
    "slow_right",
)

_FRACTIONS = np.array(
    [
        [1.0, 1.0, 1.0, 1.0],  # a0 forward
        [0.5, 0.5, 0.5, 0.5],  # a1 half-speed forward
        [-1.0, 1.0, -1.0, 1.0],  # a2 left turn (spin)
        [0.25, 0.5, 0.25, 0.5],  # a3 slow left turn
        [1.0, -1.0, 1.0, -1.0],  # a4 right turn (spin)
        [0.5, 0.25, 0.5, 0.25],  # a5 slow right turn
    ]
)

ACTION_TABLE: Final[NDArray[np.float64]] = _FRACTIONS * V_MAX
"""(6, 4) wheel speeds [rad/s] per action, columns in WHEEL_ORDER."""
ACTION_TABLE.setflags(write=False)

N_ACTIONS: Final[int] = ACTION_TABLE.shape[0]


def wheel_speeds(action: int) -> NDArray[np.float64]:
    """Wheel speeds (FL, FR, RL, RR) [rad/s] of a discrete action.

    Raises:
        ValueError: ``action`` is not an integer in [0, N_ACTIONS).
    """
    if isinstance(action, bool) or not isinstance(action, int | np.integer):
        raise ValueError(f"action must be an integer, got {type(action).__name__}")
    if not 0 <= int(action) < N_ACTIONS:
        raise ValueError(f"action must be in [0, {N_ACTIONS}), got {action}")
    speeds: NDArray[np.float64] = ACTION_TABLE[int(action)].copy()
    return speeds


def is_abrupt_switch(previous: int | None, current: int) -> bool:
    """Whether going from ``previous`` to ``current`` is an abrupt switch (reward Eq 17).

    Abrupt means some wheel's commanded speed changes by more than v_max, i.e. a wheel is
    reversed while turning fast (forward <-> spin, left spin <-> right spin). The first
    decision of an episode (``previous is None``) is smooth.
    """
    if previous is None:
        return False
    delta = np.abs(ACTION_TABLE[current] - ACTION_TABLE[previous])
    return bool(delta.max() > V_MAX + 1e-9)
