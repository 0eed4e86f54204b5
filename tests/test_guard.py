"""The collision guard (controller/guard.py): a forward-driving action into a known obstacle
becomes the spin towards the route; everything else passes as it is."""

from __future__ import annotations

import math

import numpy as np
import pytest

from econav.controller.actions import ACTION_NAMES, N_ACTIONS
from econav.controller.guard import DRIVES_FORWARD, GUARD_REACH_M, LEFT_SPIN, RIGHT_SPIN, Guard
from econav.controller.map_file import SurveyMap
from econav.controller.recovery import FORWARD_HALF_WIDTH_M, FORWARD_REACH_M, Room
from econav.controller.route import RouteProgress

ROUTE_LEFT = RouteProgress(np.array([[0.0, 0.0], [0.0, 2.0]]))  # north of a rover facing east
ROUTE_RIGHT = RouteProgress(np.array([[0.0, 0.0], [0.0, -2.0]]))


def post_map(post=(1.0, 0.0), radius=0.1, size=5.0, res=0.1):
    n = round(size / res) + 1
    xs = -size / 2 + np.arange(n) * res
    gx, gy = np.meshgrid(xs, xs)
    ob = np.hypot(gx - post[0], gy - post[1]) <= radius
    return SurveyMap(np.zeros((n, n)), ob, -size / 2, -size / 2, res, 0.05)


def test_forward_driving_actions_are_the_forward_and_the_slow_turns():
    names = {ACTION_NAMES[a] for a in DRIVES_FORWARD}
    assert names == {"forward", "half_forward", "slow_left", "slow_right"}


def test_into_a_post_ahead_every_forward_action_becomes_the_spin_towards_the_route():
    guard = Guard(Room(post_map((0.8, 0.0))))  # its edge 0.7 m ahead: 0.45 m beyond the front face
    for a in range(N_ACTIONS):
        want = LEFT_SPIN if a in DRIVES_FORWARD else a
        assert guard.check(a, ROUTE_LEFT, 0.0, 0.0, 0.0) == want
        want = RIGHT_SPIN if a in DRIVES_FORWARD else a
        assert guard.check(a, ROUTE_RIGHT, 0.0, 0.0, 0.0) == want
    assert guard.replaced == 2 * len(DRIVES_FORWARD)


@pytest.mark.parametrize(
    "x, y, heading",
    [(-0.5, 0.0, 0.0),  # the post 1.2 m ahead: beyond the strip's reach
     (0.0, 0.0, math.pi),  # facing away from it
     (0.0, 0.7, 0.0),  # passing beside it, 0.6 m off its edge
     (-1.5, -1.5, 0.7)],  # nowhere near
)  # fmt: skip
def test_a_clear_way_ahead_lets_every_action_pass(x, y, heading):
    guard = Guard(Room(post_map((0.8, 0.0))))
    assert [guard.check(a, ROUTE_LEFT, x, y, heading) for a in range(N_ACTIONS)] == list(range(N_ACTIONS))
    assert guard.replaced == 0


def test_the_strip_reaches_the_front_face_plus_a_quarter_metre_and_is_the_bodys_width():
    room = Room(post_map((0.0, 0.0), radius=0.0))  # one grid point
    ahead = np.arange(0.0, GUARD_REACH_M + 0.05, 0.05)
    # clear where the post lies beyond the reach by the half-width, or beside the strip (plus
    # 0.2 m: the clearance is measured conservatively, by a cell's diagonal and at grid points)
    assert room.strip_clear(-(GUARD_REACH_M + FORWARD_HALF_WIDTH_M + 0.2), 0.0, 0.0, ahead)
    assert not room.strip_clear(-GUARD_REACH_M + 0.1, 0.0, 0.0, ahead)
    assert room.strip_clear(-0.3, FORWARD_HALF_WIDTH_M + 0.25, 0.0, ahead)
    assert not room.strip_clear(-0.3, FORWARD_HALF_WIDTH_M - 0.05, 0.0, ahead)


def test_the_strips_end_exactly_at_their_reach_on_any_grid():
    for res in (0.05, 0.1, 0.3, 1.0, 10.0):
        room = Room(post_map(size=40.0, res=res, radius=-1.0))  # no obstacle
        ahead = Guard(room)._ahead
        assert ahead[0] == 0.0 and ahead[-1] == pytest.approx(GUARD_REACH_M, abs=1e-12)
        assert np.diff(ahead).max() <= res / 2 + 1e-12
        assert room._reach[-1] == pytest.approx(FORWARD_REACH_M, abs=1e-12)
    # on a 1 m grid the strip stops at its reach: the map's edge 0.85 m beyond the front face
    # leaves it clear, 0.35 m beyond blocks it
    guard = Guard(Room(post_map(size=40.0, res=1.0, radius=-1.0)))
    assert guard.check(0, ROUTE_LEFT, 20.0 - 1.1, 0.0, 0.0) == 0
    assert guard.check(0, ROUTE_LEFT, 20.0 - 0.6, 0.0, 0.0) == LEFT_SPIN


def test_the_map_edge_and_a_mark_block_the_way_like_an_obstacle():
    room = Room(post_map((0.0, -2.0)))  # the map ends at +-2.5 m
    guard = Guard(room)
    assert guard.check(0, ROUTE_LEFT, 1.7, 0.0, 0.0) == LEFT_SPIN  # 0.8 m from the edge, facing it
    assert guard.check(0, ROUTE_LEFT, 1.7, 0.0, math.pi) == 0
    room.marks.append((0.0, 1.0, 0.3))
    assert guard.check(0, ROUTE_RIGHT, 0.0, 0.0, math.pi / 2) == RIGHT_SPIN


def test_without_room_to_spin_the_action_stands():
    # a post 0.4 m ahead of the centre: the spin would sweep into it as well
    guard = Guard(Room(post_map((0.4, 0.0))))
    assert guard.check(0, ROUTE_LEFT, 0.0, 0.0, 0.0) == 0 and guard.replaced == 0


def test_a_pose_that_is_not_finite_leaves_the_action_as_it_is():
    guard = Guard(Room(post_map((0.8, 0.0))))
    for pose in [(math.nan, 0.0, 0.0), (0.0, math.inf, 0.0), (0.0, 0.0, math.nan)]:
        assert guard.check(0, ROUTE_LEFT, *pose) == 0
    assert guard.replaced == 0


def test_the_strip_check_is_the_clearance_of_every_point_of_the_strip():
    # many posts and the map's edge: the fast check agrees with the point-by-point definition
    n = 51
    xs = -2.5 + np.arange(n) * 0.1
    gx, gy = np.meshgrid(xs, xs)
    rng = np.random.default_rng(3)
    ob = np.zeros((n, n), bool)
    for px, py in rng.uniform(-2.5, 2.5, (8, 2)):
        ob |= np.hypot(gx - px, gy - py) <= 0.15
    room = Room(SurveyMap(np.zeros((n, n)), ob, -2.5, -2.5, 0.1, 0.05))
    ahead = Guard(room)._ahead
    blocked = 0
    for x, y, h in zip(
        rng.uniform(-3, 3, 3000), rng.uniform(-3, 3, 3000), rng.uniform(-4, 4, 3000), strict=True
    ):
        points = [room.clearance(x + d * math.cos(h), y + d * math.sin(h)) for d in ahead]
        want = min(points) >= FORWARD_HALF_WIDTH_M
        assert room.strip_clear(x, y, h, ahead) == want, (x, y, h)
        blocked += not want
    assert 0.2 < blocked / 3000 < 0.95  # both answers are exercised


def test_a_mark_beside_the_strip_blocks_it_within_the_half_width():
    room = Room(post_map((-2.0, -2.0)))
    ahead = Guard(room)._ahead
    for lateral, clear in (
        (FORWARD_HALF_WIDTH_M + 0.3 + 0.01, True),
        (FORWARD_HALF_WIDTH_M + 0.3 - 0.01, False),
    ):
        room.marks[:] = [(0.27, lateral, 0.3)]  # between two of the strip's points, beside it
        assert room.strip_clear(0.0, 0.0, 0.0, ahead) is clear
