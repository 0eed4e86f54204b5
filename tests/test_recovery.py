"""The stuck detector, its manoeuvres and the room they need (econav.controller.recovery), fed by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from econav.controller.map_file import SurveyMap
from econav.controller.recovery import (
    FORWARD,
    LEFT_SPIN,
    RIGHT_SPIN,
    SPIN_CLEAR_M,
    Recovery,
    RecoveryConfig,
    Room,
)
from econav.errors import ConfigError

SLOW_LEFT = 3
CFG = RecoveryConfig(window=10, min_progress_m=0.25, min_turn_rad=0.35, spin_decisions=2, forward_decisions=3,
                     forward_after_rock=1)  # fmt: skip


def room(forward: bool = True, spin: bool = True):
    return lambda a: forward if a == FORWARD else spin


ANY = room()


def feed(rec: Recovery, n: int, travelled: float = 1.0, heading: float = 0.0, action: int | None = FORWARD,
         left: bool = True, forward: bool = True, spin: bool = True) -> list[int | None]:  # fmt: skip
    return [rec.update(travelled, heading, action, left, room(forward, spin)) for _ in range(n)]


def test_a_rover_that_moves_or_turns_is_never_overridden():
    rec = Recovery(CFG)
    assert all(rec.update(0.05 * k, 0.0, FORWARD, True, ANY) is None for k in range(100))
    rec = Recovery(CFG)
    assert all(rec.update(1.0, 0.1 * k, LEFT_SPIN, True, ANY) is None for k in range(100))
    rec = Recovery(CFG)  # a full turn in a window: the net change is ~0, the excursion is not
    assert all(rec.update(1.0, 2 * math.pi * k / 9, LEFT_SPIN, True, ANY) is None for k in range(100))
    rec = Recovery(CFG)  # heading noise round +-pi is no turn, and stuck there is stuck
    noisy = [math.pi - 0.02 if k % 2 else -math.pi + 0.02 for k in range(10)]
    assert [rec.update(1.0, h, FORWARD, True, ANY) for h in noisy][-1] == LEFT_SPIN
    assert rec.manoeuvres == 1


def test_a_stalled_rover_is_rocked_towards_the_route_then_driven_forward_then_both():
    rec = Recovery(CFG)
    assert feed(rec, 9, action=SLOW_LEFT) == [None] * 9
    first = [*feed(rec, 1, action=SLOW_LEFT), *feed(rec, 3)]  # the 10th stalled decision starts it
    assert first == [LEFT_SPIN, LEFT_SPIN, RIGHT_SPIN, RIGHT_SPIN]
    assert feed(rec, 9) == [None] * 9  # a fresh window
    assert feed(rec, 4) == [FORWARD] * 3 + [None]
    assert feed(rec, 8) == [None] * 8
    assert feed(rec, 6) == [RIGHT_SPIN, RIGHT_SPIN, LEFT_SPIN, LEFT_SPIN, FORWARD, None]
    assert rec.manoeuvres == 3


def test_the_route_on_the_right_rocks_right_first():
    rec = Recovery(CFG)
    assert feed(rec, 10, left=False)[-1] == RIGHT_SPIN


def test_a_rover_stalled_spinning_is_driven_forward_first_then_rocked():
    rec = Recovery(CFG)
    assert feed(rec, 10, action=LEFT_SPIN)[-1] == FORWARD
    feed(rec, 2)
    # the cycle goes on from where it began: forward, then both (away first), then the rock
    assert feed(rec, 10, action=FORWARD)[-1] == RIGHT_SPIN


def test_progress_resets_the_attempts():
    rec = Recovery(CFG)
    feed(rec, 13)  # the first manoeuvre (a rock)
    moving = [rec.update(1.0 + 0.1 * k, 0.0, FORWARD, True, ANY) for k in range(10)]
    assert moving == [None] * 10
    stalled = [a for a in feed(rec, 10, travelled=2.0) if a is not None]
    assert stalled[0] == LEFT_SPIN  # the first manoeuvre again, not the second (forward)


def test_each_step_needs_room_when_it_comes():
    rec = Recovery(CFG)
    assert feed(rec, 10, action=LEFT_SPIN)[-1] == FORWARD
    assert feed(rec, 1, forward=False) == [None]  # a hit ahead mid-manoeuvre ends it
    assert not rec.active
    assert feed(rec, 9) == [None] * 9  # and the window starts afresh
    rec = Recovery(CFG)
    assert feed(rec, 10)[-1] == LEFT_SPIN
    assert feed(rec, 3, spin=False) == [None] * 3  # no room to spin any more
    rec = Recovery(CFG)
    assert feed(rec, 50, forward=False, spin=False) == [None] * 50
    assert rec.manoeuvres == 0  # a manoeuvre with no step it may drive is not counted


def test_not_driving_ends_a_manoeuvre_and_is_never_stuck():
    rec = Recovery(CFG)
    assert feed(rec, 10)[-1] == LEFT_SPIN and rec.active
    assert feed(rec, 1, action=None) == [None] and not rec.active  # stopped mid-manoeuvre
    assert feed(rec, 9) == [None] * 9  # restarted: nothing left over, a fresh window
    rec = Recovery(CFG)
    assert feed(rec, 50, action=None) == [None] * 50  # stopped, or the driver not enabled


def test_a_sample_that_is_not_finite_is_skipped_not_a_reset():
    rec = Recovery(CFG)
    out = [rec.update(math.nan if k % 4 == 3 else 1.0, 0.0, FORWARD, True, ANY) for k in range(13)]
    assert out[-1] == LEFT_SPIN and out[:-1] == [None] * 12  # 10 finite samples, 3 skipped


def test_active_holds_for_every_step_of_a_manoeuvre():
    rec = Recovery(CFG)
    flags = []
    for _ in range(14):
        rec.update(1.0, 0.0, FORWARD, True, ANY)
        flags.append(rec.active)
    assert flags == [False] * 9 + [True] * 4 + [False]


def test_a_new_route_starts_a_fresh_window():
    rec = Recovery(CFG)
    feed(rec, 9)
    rec.reset()
    assert feed(rec, 9) == [None] * 9


BAD = [
    ("window", 0),
    ("window", 2.5),
    ("spin_decisions", True),
    ("min_progress_m", 0.0),
    ("min_turn_rad", math.inf),
]


@pytest.mark.parametrize("field, value", BAD)
def test_bad_settings_are_refused_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        RecoveryConfig(**{field: value})


def post_map(post=(1.0, 0.0), size=5.0, res=0.1):
    """A flat map from -size/2 to size/2 with one 0.1 m post."""
    n = round(size / res) + 1
    xs = -size / 2 + np.arange(n) * res
    gx, gy = np.meshgrid(xs, xs)
    ob = np.hypot(gx - post[0], gy - post[1]) <= 0.1
    return SurveyMap(np.zeros((n, n)), ob, -size / 2, -size / 2, res, 0.05)


def test_room_to_spin_counts_the_post_the_cells_and_the_marks():
    m = post_map()
    room = Room(m)
    assert not room.spin(0.5, 0.0)
    assert room.spin(-1.0, 0.0)
    jj, ii = np.nonzero(m.obstacles)
    cx, cy = m.x_min + ii * m.resolution, m.y_min + jj * m.resolution
    h = m.resolution / 2
    for x in np.linspace(0.0, 2.0, 41):  # nowhere nearer an obstacle cell's edge than the limit
        for y in np.linspace(-1.0, 1.0, 41):
            if room.spin(x, y):
                edge = np.hypot(np.maximum(np.abs(cx - x) - h, 0), np.maximum(np.abs(cy - y) - h, 0))
                assert edge.min() >= SPIN_CLEAR_M
    room.marks.append((-1.3, 0.0, 0.2))
    assert not room.spin(-1.0, 0.0)
    assert not room.spin(2.6, 0.0)  # off the map


def test_room_to_drive_forward_is_the_swept_strip_on_the_map():
    room = Room(post_map((1.0, 0.2)))  # beside the range beams' line, inside the body's width
    assert not room.forward(0.0, 0.0, 0.0)
    assert room.forward(0.0, 0.0, math.pi)  # the other way
    assert room.forward(0.0, -0.5, 0.0)  # a strip that passes it
    assert not room.forward(1.9, -1.5, 0.0)  # off the map's edge at 2.5


def test_a_manoeuvre_step_may_be_driven_only_with_its_room():
    room = Room(post_map((1.0, 0.2)))
    assert room.may_drive(FORWARD, 0.0, -0.5, 0.0, (2.0, 2.0))
    assert not room.may_drive(FORWARD, 0.0, -0.5, 0.0, (2.0, 0.5))  # a range hit ahead
    assert not room.may_drive(FORWARD, 0.0, 0.0, 0.0, (2.0, 2.0))  # the post in the strip
    assert room.may_drive(LEFT_SPIN, -1.0, 0.0, 0.0, (0.1, 0.1)) and not room.may_drive(
        RIGHT_SPIN, 0.6, 0.2, 0.0, (2.0, 2.0)
    )


def test_the_map_edge_and_a_pose_that_is_not_finite_leave_no_room():
    room = Room(post_map())  # the map ends at +-2.5 m
    assert room.spin(1.9, -1.5) and not room.spin(2.1, -1.5)  # a spin sweeps past the edge
    assert room.forward(-2.0, -1.0, 0.0) and not room.forward(-2.0, 2.3, 0.0)  # its side off the map
    assert not room.may_drive(FORWARD, -2.0, -1.0, math.nan, (2.0, 2.0))
    assert not room.may_drive(LEFT_SPIN, math.inf, -1.0, 0.0, (2.0, 2.0))
    assert not room.may_drive(FORWARD, -2.0, -1.0, 0.0, (2.0, math.nan))
