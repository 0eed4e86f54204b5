"""The stuck detector and its manoeuvres (econav.controller.recovery), fed by hand."""

from __future__ import annotations

import math

import pytest

from econav.controller.recovery import FORWARD, LEFT_SPIN, RIGHT_SPIN, Recovery, RecoveryConfig
from econav.errors import ConfigError

SLOW_LEFT = 3
CFG = RecoveryConfig(window=10, min_progress_m=0.25, min_turn_rad=0.35, spin_decisions=2, forward_decisions=3,
                     forward_after_rock=1)  # fmt: skip


def feed(rec: Recovery, n: int, travelled: float = 1.0, heading: float = 0.0, action: int = FORWARD,
         left: bool = True, clear: bool = True, spin: bool = True) -> list[int | None]:  # fmt: skip
    return [rec.update(travelled, heading, action, left, clear, spin) for _ in range(n)]


def test_a_rover_that_moves_or_turns_is_never_overridden():
    rec = Recovery(CFG)
    assert all(rec.update(0.05 * k, 0.0, FORWARD, True, True, True) is None for k in range(100))
    rec = Recovery(CFG)
    assert all(rec.update(1.0, 0.1 * k, LEFT_SPIN, True, True, True) is None for k in range(100))
    assert rec.manoeuvres == 0


def test_a_stalled_rover_is_rocked_towards_the_route_then_driven_forward_then_both():
    rec = Recovery(CFG)
    assert feed(rec, 9, action=SLOW_LEFT) == [None] * 9
    first = [*feed(rec, 1, action=SLOW_LEFT), *feed(rec, 3)]  # the 10th stalled decision starts it
    assert first == [LEFT_SPIN, LEFT_SPIN, RIGHT_SPIN, RIGHT_SPIN]
    assert feed(rec, 9) == [None] * 9  # a fresh window
    second = [*feed(rec, 1), *feed(rec, 2)]
    assert second == [FORWARD] * 3
    assert feed(rec, 9) == [None] * 9
    third = [*feed(rec, 1), *feed(rec, 4)]
    assert third == [RIGHT_SPIN, RIGHT_SPIN, LEFT_SPIN, LEFT_SPIN, FORWARD]
    assert rec.manoeuvres == 3


def test_the_route_on_the_right_rocks_right_first():
    rec = Recovery(CFG)
    assert feed(rec, 10, left=False)[-1] == RIGHT_SPIN


def test_a_rover_stalled_spinning_is_driven_forward_first():
    rec = Recovery(CFG)
    assert feed(rec, 10, action=LEFT_SPIN)[-1] == FORWARD


def test_progress_resets_the_attempts():
    rec = Recovery(CFG)
    feed(rec, 13)  # the first manoeuvre (a rock)
    moving = [rec.update(1.0 + 0.1 * k, 0.0, FORWARD, True, True, True) for k in range(10)]
    assert moving == [None] * 10
    stalled = [a for a in feed(rec, 10, travelled=2.0) if a is not None]
    assert stalled[0] == LEFT_SPIN  # the first manoeuvre again, not the second (forward)


def test_no_forward_with_a_hit_ahead_and_no_spin_beside_an_obstacle():
    rec = Recovery(CFG)
    assert feed(rec, 10, action=LEFT_SPIN, clear=False)[-1] is None  # forward refused: wait a window
    assert feed(rec, 10, action=LEFT_SPIN, clear=False)[-1] == LEFT_SPIN  # then the rock
    rec = Recovery(CFG)
    assert feed(rec, 10, spin=False)[-1] is None  # a rock refused: nothing, the window starts again
    assert feed(rec, 10, spin=False)[-1] == FORWARD  # the next manoeuvre goes forward
    assert rec.manoeuvres == 1
    rec = Recovery(CFG)
    assert feed(rec, 50, clear=False, spin=False) == [None] * 50
    assert rec.manoeuvres == 0


def test_stopped_or_blind_is_not_stuck():
    rec = Recovery(CFG)
    assert [rec.update(1.0, 0.0, None, True, True, True) for _ in range(50)] == [None] * 50
    assert [rec.update(math.nan, 0.0, FORWARD, True, True, True) for _ in range(50)] == [None] * 50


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
