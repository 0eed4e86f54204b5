import math

import numpy as np
import pytest

from econav.controller.route import (
    AHEAD_SCALE_M,
    GOAL_OBS_NAMES,
    GOAL_OBS_SIZE,
    RouteProgress,
    body_frame,
    goal_features,
    goal_observation,
)
from econav.controller.state import OBS_SIZE

L_ROUTE = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0]])


def test_body_frame_is_forward_and_left():
    assert body_frame(0, 0, 0.0, 1, 0) == pytest.approx((1, 0))
    assert body_frame(0, 0, math.pi / 2, 1, 0) == pytest.approx((0, -1))  # facing north: east is right
    assert body_frame(1, 1, math.pi, 0, 1) == pytest.approx((1, 0))


def test_progress_moves_forward_only_and_reports_offset():
    p = RouteProgress(L_ROUTE)
    assert p.length_m == pytest.approx(8.0, abs=0.05)
    gained = p.update(2.0, 0.3)
    assert gained == pytest.approx(2.0, abs=0.06) and p.offset_m == pytest.approx(0.3, abs=0.01)
    assert p.update(0.0, 0.0) == 0.0 and p.travelled_m == pytest.approx(2.0, abs=0.05)  # never back
    p.update(3.6, 0.0)
    p.update(4.0, 1.0)
    assert p.travelled_m == pytest.approx(5.0, abs=0.05) and p.remaining_m == pytest.approx(3.0, abs=0.05)
    assert p.ahead(100.0) == pytest.approx([4.0, 4.0])


def test_progress_searches_a_bounded_window():
    p = RouteProgress(np.array([[0.0, 0.0], [10.0, 0.0]]))
    p.update(9.0, 0.0)  # beyond the 2 m window: the nearest point in it, not a jump to 9 m
    assert p.travelled_m == pytest.approx(2.0, abs=0.06)


def test_goal_features_layout():
    p = RouteProgress(L_ROUTE)
    p.update(0.0, 0.0)
    f = goal_features(0.0, 0.0, 0.0, (4.0, 4.0), p)
    assert f.shape == (GOAL_OBS_SIZE - OBS_SIZE,) and f.dtype == np.float32
    assert np.all((f >= 0) & (f <= 1))
    assert f[0] == pytest.approx((4 / 10 + 1) / 2) and f[1] == pytest.approx((4 / 10 + 1) / 2)
    assert f[2] == pytest.approx((0.5 / AHEAD_SCALE_M + 1) / 2) and f[3] == pytest.approx(0.5)  # 0.5 m ahead
    assert f[-1] == pytest.approx(0.0)
    turned = goal_features(0.0, 0.0, math.pi, (4.0, 4.0), p)  # facing away: the route is behind
    assert turned[2] < 0.5


def test_goal_observation_appends_to_the_paper_state():
    p = RouteProgress(L_ROUTE)
    base = np.linspace(0, 1, OBS_SIZE).astype(np.float32)
    obs = goal_observation(base, 0.0, 0.0, 0.0, (4.0, 4.0), p)
    assert obs.shape == (GOAL_OBS_SIZE,) and len(GOAL_OBS_NAMES) == GOAL_OBS_SIZE
    assert np.array_equal(obs[:OBS_SIZE], base)
    assert GOAL_OBS_NAMES[OBS_SIZE : OBS_SIZE + 2] == ("goal_fwd", "goal_left")
