import math

import numpy as np
import pytest

from econav.firmware_sim.rover import PIONEER_3AT
from econav.firmware_sim.worldgen import KINDS, make_world, start_goal_connected


@pytest.fixture(scope="module")
def worlds():
    return {k: make_world(k) for k in KINDS}


def test_same_seed_same_world_other_seed_new_world():
    a, b, c = make_world("forest", 5), make_world("forest", 5), make_world("forest", 6)
    np.testing.assert_array_equal(a.heights, b.heights)
    assert a.obstacles == b.obstacles
    assert not np.array_equal(a.heights, c.heights)
    assert a.obstacles != c.obstacles
    assert make_world("forest").seed == 0


@pytest.mark.parametrize("kind", KINDS)
def test_size_start_and_goal(worlds, kind):
    w = worlds[kind]
    assert w.size == pytest.approx((20.0, 20.0))
    assert 14.0 <= math.dist(w.start, w.goal) <= 16.0
    assert w.contains(*w.start, margin=1.0) and w.contains(*w.goal, margin=1.0)
    for ob in w.obstacles:
        assert math.dist((ob.x, ob.y), w.start) > ob.radius + 1.0
        assert math.dist((ob.x, ob.y), w.goal) > ob.radius + 1.0


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("seed", [0, 1, 2, 3, 17])
def test_start_and_goal_are_joined_by_drivable_ground(kind, seed):
    assert start_goal_connected(make_world(kind, seed))


def test_kinds_differ_as_the_paper_intends(worlds):
    st = {k: w.stats(PIONEER_3AT.max_grade) for k, w in worlds.items()}
    # forest: many more obstacles than the desert; rocky: boulders in between
    density = {k: v["obstacles_per_100m2"] for k, v in st.items()}
    assert density["forest"] > 2 * density["rocky"] > 4 * density["desert"] > 0
    # rocky: the roughest ground, with patches too steep to drive
    assert st["rocky"]["grade_mean"] > 1.3 * max(st["desert"]["grade_mean"], st["forest"]["grade_mean"])
    assert st["rocky"]["frac_over_max_grade"] > 0.02
    # desert and forest: almost all ground drivable
    assert st["desert"]["frac_over_max_grade"] < 0.01 and st["forest"]["frac_over_max_grade"] < 0.01
    # desert dunes are long: the tallest relief
    assert st["desert"]["height_range_m"] > st["forest"]["height_range_m"]


def test_height_at_interpolates_the_grid(worlds):
    w = worlds["desert"]
    assert float(w.height_at(w.x_min + 0.3, w.y_min + 0.5)) == pytest.approx(w.heights[5, 3])
    mid = float(w.height_at(w.x_min + 0.35, w.y_min + 0.5))
    assert mid == pytest.approx((w.heights[5, 3] + w.heights[5, 4]) / 2)


def test_bad_kind_and_seed():
    with pytest.raises(ValueError, match="unknown world 'moon'"):
        make_world("moon")
    with pytest.raises(ValueError, match="seed"):
        make_world("desert", -1)
