import math
import subprocess
import sys

import numpy as np
import pytest
from scipy import ndimage

from econav.firmware_sim.rover import PIONEER_3AT
from econav.firmware_sim.worldgen import KINDS, PAPER_KINDS, drivable_mask, make_world, start_goal_connected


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


def test_kinds():
    assert PAPER_KINDS == ("desert", "forest", "rocky")
    assert KINDS == ("desert", "forest", "rocky", "hills")  # a kind's index seeds it: new kinds go last


@pytest.mark.parametrize("kind", PAPER_KINDS)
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
    st = {k: worlds[k].stats(PIONEER_3AT.max_grade) for k in PAPER_KINDS}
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


# The paper's default worlds, pinned so that a new kind or a new KindSpec field cannot change
# them: (heights[100, 100], heights[37, 163], obstacle count, first obstacle's x, y, radius).
PAPER_WORLDS = {
    "desert": (
        0.30165884937365856,
        0.6109491376070216,
        8,
        (2.3945812297056737, -2.92386194018897, 0.3040376775906306),
    ),
    "forest": (
        0.3677705243303425,
        0.45878898011274366,
        70,
        (-4.703015509760047, 1.5988407162502671, 0.2007065318378985),
    ),
    "rocky": (
        0.5735078127394384,
        0.7476124505344937,
        25,
        (9.369023554068827, 8.326656959001982, 0.48665110259353705),
    ),
}


@pytest.mark.parametrize("kind", PAPER_KINDS)
def test_paper_worlds_are_unchanged(worlds, kind):
    w = worlds[kind]
    h1, h2, n, (x, y, r) = PAPER_WORLDS[kind]
    assert w.heights.shape == (201, 201) and (w.x_min, w.y_min) == (-10.0, -10.0)
    assert w.heights[100, 100] == pytest.approx(h1, abs=1e-12)
    assert w.heights[37, 163] == pytest.approx(h2, abs=1e-12)
    ob = w.obstacles[0]
    assert len(w.obstacles) == n
    assert (ob.x, ob.y, ob.radius) == pytest.approx((x, y, r), abs=1e-12)


def line_heights(w, step=0.05):
    """Terrain heights [m] along the straight start-goal line, every ``step`` metres."""
    k = math.ceil(math.dist(w.start, w.goal) / step) + 1
    return w.height_at(np.linspace(w.start[0], w.goal[0], k), np.linspace(w.start[1], w.goal[1], k))


@pytest.fixture(scope="module")
def hills():
    return {s: make_world("hills", s) for s in range(5)}


def test_hills_is_a_large_world_of_firm_grassland(hills):
    w = hills[0]
    assert w.size == pytest.approx((50.0, 50.0))
    assert w.resolution == pytest.approx(0.1)
    assert w.bounds == pytest.approx((-25.0, 25.0, -25.0, 25.0))
    assert w.rolling_resistance == pytest.approx(0.05)
    assert math.dist(w.start, w.goal) >= 40.0
    assert w.contains(*w.start, margin=2.0) and w.contains(*w.goal, margin=2.0)


@pytest.mark.parametrize("seed", range(5))
def test_hills_relief_is_tall_but_drivable(hills, seed):
    w = hills[seed]
    st = w.stats(PIONEER_3AT.max_grade)
    assert 4.0 <= st["height_range_m"] <= 8.0
    assert float(np.percentile(w.grade(), 99)) == pytest.approx(0.30, abs=0.01)
    assert st["frac_over_max_grade"] < 0.01
    assert len(w.obstacles) <= 10
    for ob in w.obstacles:
        assert math.dist((ob.x, ob.y), w.start) > ob.radius + 1.0
        assert math.dist((ob.x, ob.y), w.goal) > ob.radius + 1.0


@pytest.mark.parametrize("seed", range(5))
def test_hills_a_massif_stands_between_start_and_goal_and_a_way_around_it_is_lower(hills, seed):
    w = hills[seed]
    z = line_heights(w)
    d = np.diff(z)
    assert d[d > 0].sum() > 1.5  # the straight line climbs
    top = float(z.max())
    assert top > max(z[0], z[-1]) + 1.5  # over a rise between start and goal
    # ... which drivable ground at least 1.5 m lower than the line's top goes around
    labels, _ = ndimage.label(drivable_mask(w) & (w.heights <= top - 1.5))
    ends = [
        labels[round((y - w.y_min) / w.resolution), round((x - w.x_min) / w.resolution)]
        for x, y in (w.start, w.goal)
    ]
    assert ends[0] != 0 and ends[0] == ends[1]


def test_hills_is_deterministic_per_seed(hills):
    a, b, c = hills[3], make_world("hills", 3), hills[4]
    np.testing.assert_array_equal(a.heights, b.heights)
    assert a.obstacles == b.obstacles
    assert not np.array_equal(a.heights, c.heights)
    assert make_world("hills").seed == 0
    np.testing.assert_array_equal(make_world("hills").heights, hills[0].heights)


def test_terrain_command_describes_the_hills(capsys):
    from econav.cli import main

    assert main(["terrain", "--world", "hills", "--seed", "3"]) == 0
    out = capsys.readouterr().out
    assert "world hills seed 3: 50 m x 50 m" in out and "height range" in out


def test_building_the_cli_loads_no_world_generator():
    code = (
        "import sys; from econav.cli import build_parser; build_parser(); "
        "print(sorted(m for m in ('numpy', 'scipy', 'econav.firmware_sim.worldgen') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr
