"""The privileged route tracker: resampling, the steering rule, and a real drive."""

import math

import numpy as np
import pytest

from econav.controller.route import resample
from econav.training.env import EconavEnv
from econav.training.oracle import plan
from econav.training.tracker import (
    FORWARD,
    LEFT_SPIN,
    RIGHT_SPIN,
    SLOW_LEFT,
    SLOW_RIGHT,
    SWEEP,
    RouteTracker,
    TrackerParams,
    cheapest_drive,
    drive,
)

STRAIGHT = np.array([[0.0, 0.0], [5.0, 0.0]])


def test_resample_keeps_the_ends_and_the_spacing():
    pts = resample(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]), 0.05)
    assert pts[0] == pytest.approx([0, 0]) and pts[-1] == pytest.approx([1, 1])
    steps = np.hypot(*np.diff(pts, axis=0).T)
    assert steps.max() <= 0.05 + 1e-9 and steps.min() > 0 and len(pts) == 41
    smooth = resample(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]), 0.05, smoothing_m=0.2)
    assert smooth[0] == pytest.approx([0, 0]) and smooth[-1] == pytest.approx([1, 1])
    corner = np.argmin(np.hypot(smooth[:, 0] - 1, smooth[:, 1]))
    assert np.hypot(smooth[corner, 0] - 1, smooth[corner, 1]) > 0.05  # the corner is cut
    with pytest.raises(ValueError, match="two distinct points"):
        resample(np.array([[1.0, 1.0], [1.0, 1.0]]), 0.05)


@pytest.mark.parametrize(
    ("yaw", "action"),
    [
        (0.0, FORWARD),
        (-0.3, SLOW_LEFT),
        (0.3, SLOW_RIGHT),
        (-math.pi / 2, LEFT_SPIN),
        (math.pi / 2, RIGHT_SPIN),
    ],
)
def test_steering_follows_the_heading_error(yaw, action):
    assert RouteTracker(STRAIGHT).act(0.0, 0.0, yaw) == action


def test_the_heading_error_wraps_at_pi():
    # route along -x, rover facing -pi + 0.3 (just left of -x): the error is -0.3 rad, a slow
    # right turn; without wrapping it would read +2pi - 0.3 and spin left
    west = np.array([[0.0, 0.0], [-5.0, 0.0]])
    assert RouteTracker(west).act(0.0, 0.0, -math.pi + 0.3) == SLOW_RIGHT
    assert RouteTracker(west).act(0.0, 0.0, math.pi - 0.3) == SLOW_LEFT


def test_a_route_that_doubles_back_is_followed_in_order():
    # out along +x for 3 m, then back 0.3 m to the side. At (0, 0.16) the return leg's end is the
    # nearest route point (a global search would aim there: a left spin); the tracker searches
    # forward from the start and steers back onto the outbound leg
    route = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 0.3], [0.0, 0.3]])
    t = RouteTracker(route, TrackerParams(lookahead_m=0.6))
    assert t.act(0.0, 0.16, 0.0) == SLOW_RIGHT
    for x in np.arange(0.0, 3.01, 0.1):  # drive the outbound leg
        t.act(float(x), 0.0, 0.0)
    assert t.act(3.0, 0.3, math.pi) == FORWARD  # on the return leg, facing back
    t.reset()
    assert t.act(0.0, 0.16, 0.0) == SLOW_RIGHT


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="lookahead_m"):
        TrackerParams(lookahead_m=0)
    with pytest.raises(ValueError, match="turn_above_rad"):
        TrackerParams(spin_above_rad=0.1, turn_above_rad=0.2)


def test_the_tracker_drives_the_shortest_desert_route_to_the_goal():
    env = EconavEnv("desert")
    route = plan(env.world).shortest
    d = drive(env, RouteTracker(route.points[:, :2]))
    env.close()
    fresh = EconavEnv("desert")  # a fresh env repeats the drive exactly (driven_minimum relies on it)
    again = drive(fresh, RouteTracker(route.points[:, :2]))
    fresh.close()
    assert (again.energy, again.steps) == (d.energy, d.steps)
    assert d.outcome == "goal"
    assert d.path_length == pytest.approx(route.length, rel=0.1)
    assert 0 < d.energy < 2 * route.energy
    assert d.positions.shape == (d.steps + 1, 3)
    assert np.hypot(*(d.positions[-1, :2] - env.world.goal)) < env.config.goal_radius


def test_the_cheapest_drive_of_the_min_energy_route_is_the_cheapest_that_arrives():
    # the experiment tables' "oracle min-energy, driven" row, over two of SWEEP's settings: driving
    # the grid route costs more than its grid figure, and less than the shortest route's
    env = EconavEnv("desert")
    routes = plan(env.world)
    seen = []
    try:
        route = routes.min_energy.points[:, :2]
        best = cheapest_drive(env, route, SWEEP[:2], lambda p, d: seen.append((p, d)))
    finally:
        env.close()
    assert best is not None and [p for p, _ in seen] == list(SWEEP[:2])
    arrived = [d.energy for _, d in seen if d.outcome == "goal"]
    assert best[1].outcome == "goal" and best[1].energy == min(arrived)
    assert routes.min_energy.energy < best[1].energy < routes.shortest.energy
