import dataclasses
import itertools
import math

import numpy as np
import pytest

from econav.controller.battery_model import BatteryModel
from econav.controller.map_file import clear_of
from econav.controller.planner import HEADINGS, BatteryPlanner
from econav.controller.terrain_map import TerrainMap
from econav.errors import ConfigError, NoRouteError

MODEL = BatteryModel(
    p_time=5.0, k_roll=1.5, k_length=1.0, k_climb=2.0, k_descent=0.5, k_turn=6.0,
    mass=12.0, cruise_speed=0.6, turn_rate=0.5,
)  # fmt: skip


def grid_map(heights, drivable=None, crr=0.05):
    h = np.asarray(heights, dtype=float)
    return TerrainMap(h, np.ones(h.shape, bool) if drivable is None else drivable, 0.1, 0.0, 0.0, crr)


def turns(route):
    d = np.diff(route.vertices[:, :2], axis=0)
    return len(d) - 1


def test_a_straight_route_on_flat_ground_costs_the_model_energy_of_its_length():
    planner = BatteryPlanner(grid_map(np.zeros((21, 51))), MODEL)
    route = planner.plan((1.0, 1.0), (4.0, 1.0), start_yaw=0.0)  # 1 m from the map's edges
    assert route.points[:, 1] == pytest.approx(1.0)
    assert route.planar_length == pytest.approx(3.0)
    expected = MODEL.energy(3.0, 0.0, 0.0, 3.0 / MODEL.cruise_speed, 0.05)
    assert route.energy_j == pytest.approx(float(expected))
    assert turns(route) == 0


def test_turning_round_first_is_charged():
    planner = BatteryPlanner(grid_map(np.zeros((21, 41))), MODEL)
    free = planner.plan((1.0, 1.0), (3.0, 1.0), start_yaw=None)
    facing_away = planner.plan((1.0, 1.0), (3.0, 1.0), start_yaw=math.pi)
    half_turn = MODEL.k_turn * math.pi + MODEL.p_time * math.pi / MODEL.turn_rate
    assert facing_away.energy_j - free.energy_j == pytest.approx(half_turn)


def test_a_goal_off_every_lattice_heading_is_reached_in_a_straight_line():
    planner = BatteryPlanner(grid_map(np.zeros((41, 41))), MODEL)
    route = planner.plan((0.2, 0.2), (3.7, 1.3), start_yaw=None)
    assert turns(route) == 0  # the lattice zigzags between two headings; the shortcut does not
    assert route.energy_j <= route.lattice_energy_j


def highest(route, terrain):
    p = route.points
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p[:, :2], axis=0).T))])
    ss = np.linspace(0.0, s[-1], 400)
    return terrain.height_at(np.interp(ss, s, p[:, 0]), np.interp(ss, s, p[:, 1])).max()


def hill(height):
    x = np.arange(81) * 0.1
    xx, yy = np.meshgrid(x, x)
    return height * np.exp(-((xx - 4.0) ** 2 + (yy - 4.0) ** 2) / (2 * 1.2**2))


def test_goes_round_a_hill_that_costs_more_to_climb_than_to_skirt():
    # a 0.5 m hill, 25 % at its steepest: drivable straight over the top
    dear_climb = BatteryModel(**{**vars(MODEL), "k_climb": 8.0})
    terrain = grid_map(hill(0.5))
    route = BatteryPlanner(terrain, dear_climb, 0.35, 0.35).plan((0.5, 4.0), (7.5, 4.0), start_yaw=0.0)
    assert highest(route, terrain) < 0.15  # skirts the summit
    free_climb = BatteryModel(**{**vars(MODEL), "k_climb": 0.0, "k_descent": 0.0})
    steep = {"max_grade": 0.35, "max_cross_grade": 0.35}  # the summit's flanks are 25 % steep
    over = BatteryPlanner(terrain, free_climb, **steep).plan((0.5, 4.0), (7.5, 4.0), start_yaw=0.0)
    assert highest(over, terrain) > 0.45  # free climbing: straight over the top
    assert route.planar_length > over.planar_length


def test_never_crosses_undrivable_ground_nor_a_too_steep_step():
    h = np.zeros((41, 41))
    free = np.ones(h.shape, bool)
    free[:35, 20] = False  # a wall with a gap at the top
    h[:, 30:] = 0.2  # a 0.2 m step: a 20 % grade over 1 m but 200 % over one cell
    planner = BatteryPlanner(grid_map(h, free), MODEL)
    terrain = grid_map(h, free)
    route = planner.plan((0.5, 0.5), (2.5, 0.5), start_yaw=0.0)
    p = route.vertices
    for a, b in itertools.pairwise(p):  # every point of every leg
        f = np.linspace(0, 1, 200)[:, None]
        xy = a[:2] + f * (b[:2] - a[:2])
        assert terrain.drivable_at(xy[:, 0], xy[:, 1]).all()
    assert route.points[:, 1].max() >= 3.5  # through the gap
    assert np.hypot(*np.diff(route.points[:, :2], axis=0).T).max() <= 0.05 + 1e-9  # dense samples
    with pytest.raises(NoRouteError, match="no drivable route"):
        planner.plan((0.5, 0.5), (3.5, 0.5))


def tilted(grade):
    """A 4 x 4 m plane rising ``grade`` to the north."""
    y = np.arange(41) * 0.1
    return grid_map(np.repeat((grade * y)[:, None], 41, axis=1))


def test_a_route_along_a_slope_the_rover_holds_runs_straight_but_not_across_a_steeper_one():
    route = BatteryPlanner(tilted(0.1), MODEL).plan((0.5, 2.0), (3.5, 2.0), start_yaw=0.0)
    assert turns(route) == 0 and route.points[:, 1] == pytest.approx(2.0)
    # 25 %: every lattice heading climbs more than 20 % or crosses more than 15 %
    with pytest.raises(NoRouteError, match="no drivable route"):
        BatteryPlanner(tilted(0.25), MODEL).plan((0.5, 2.0), (3.5, 2.0), start_yaw=0.0)
    allowed = BatteryPlanner(tilted(0.25), MODEL, max_cross_grade=0.3).plan((0.5, 2.0), (3.5, 2.0), 0.0)
    assert turns(allowed) == 0


def steepest_across(route, terrain):
    """The largest grade across the route's heading at its points' nearest grid points."""
    gy, gx = np.gradient(terrain.heights, 0.1)
    p = route.points
    heading = np.arctan2(np.diff(p[:, 1]), np.diff(p[:, 0]))
    j, i = np.rint(p[:-1, 1] / 0.1).astype(int), np.rint(p[:-1, 0] / 0.1).astype(int)
    return float(np.abs(gy[j, i] * np.cos(heading) - gx[j, i] * np.sin(heading)).max())


def test_no_point_of_a_route_crosses_ground_steeper_than_the_cross_limit():
    terrain = grid_map(hill(0.5))  # flanks up to 25 % steep
    skirting = BatteryPlanner(terrain, MODEL, max_grade=0.35, max_cross_grade=0.35)
    assert steepest_across(skirting.plan((0.5, 4.0), (7.5, 4.0), start_yaw=0.0), terrain) > 0.15
    held = BatteryPlanner(terrain, MODEL, max_grade=0.35, max_cross_grade=0.1)
    assert steepest_across(held.plan((0.5, 4.0), (7.5, 4.0), start_yaw=0.0), terrain) <= 0.1 + 1e-9


@pytest.mark.parametrize(
    "start, goal, says",
    [((-1.0, 0.0), (1.0, 1.0), "start .* outside"), ((0.5, 0.5), (9.0, 0.5), "goal .* outside"),
     ((2.0, 0.5), (0.5, 0.5), "start .* not drivable")],
)  # fmt: skip
def test_bad_ends_are_refused(start, goal, says):
    free = np.ones((41, 41), bool)
    free[5, 20] = False
    with pytest.raises(NoRouteError, match=says):
        BatteryPlanner(grid_map(np.zeros((41, 41)), free), MODEL).plan(start, goal)


def test_headings_are_the_sixteen_neighbour_directions_in_order():
    assert len(HEADINGS) == 16
    assert np.all(np.diff(np.unwrap(HEADINGS)) > 0)


@pytest.mark.parametrize(
    "change, says",
    [({"heights": np.full((3, 3), np.nan)}, "finite"), ({"resolution": 0.0}, "resolution"),
     ({"drivable": np.ones((2, 2), bool)}, "drivable"), ({"rolling_resistance": -0.1}, "rolling")],
)  # fmt: skip
def test_a_bad_map_is_refused(change, says):
    values = {"heights": np.zeros((3, 3)), "drivable": np.ones((3, 3), bool), "resolution": 0.1,
              "x_min": 0.0, "y_min": 0.0, "rolling_resistance": 0.05, **change}  # fmt: skip
    with pytest.raises(ConfigError, match=says):
        TerrainMap(**values)


def test_a_route_over_rough_ground_keeps_a_finite_energy_no_more_than_its_lattice_cost():
    # rocky seed 7: a lattice move whose half-cell steps are steeper than its end-to-end grade,
    # which the line check refuses; the route's energy counted it as inf
    from econav.controller.battery_model import load
    from econav.firmware_sim.maps import terrain_map
    from econav.firmware_sim.worldgen import make_world

    world = make_world("rocky", 7)
    route = BatteryPlanner(terrain_map(world), load()).plan(world.start, world.goal, world.start_yaw)
    assert math.isfinite(route.energy_j)
    assert route.energy_j <= route.lattice_energy_j + 1e-6


def test_the_planner_map_of_a_world_keeps_the_footprint_off_the_map_edge():
    # the hills 5009 and rocky 5009 held-out pairs had routes 0-0.1 m from the edge, where the
    # rover leaves the world
    from econav.firmware_sim.maps import CLEARANCE_M, terrain_map
    from econav.firmware_sim.rover import PIONEER_3AT
    from econav.firmware_sim.worldgen import make_world

    world = make_world("desert", 3)
    terrain = terrain_map(world)
    ny, nx = terrain.shape
    res = terrain.resolution
    gx, gy = np.meshgrid(np.arange(nx) * res, np.arange(ny) * res)
    to_edge = np.minimum.reduce([gx, gx[0, -1] - gx, gy, gy[-1, 0] - gy])
    margin = PIONEER_3AT.radius + CLEARANCE_M
    assert not terrain.drivable[to_edge < margin - 1e-9].any()
    assert terrain.drivable[(to_edge > margin + res) & (to_edge < margin + 3 * res)].mean() > 0.8
    # a route between two points near the same edge runs along it no nearer than the margin
    flat = np.zeros((61, 101))
    near_edge = grid_map(flat, clear_of(np.zeros(flat.shape, bool), 0.1, 0.6))
    route = BatteryPlanner(near_edge, MODEL).plan((1.0, 0.8), (9.0, 0.8), 0.0)
    assert float(np.min(route.points[:, 1])) >= 0.6 - 1e-9
    assert float(np.max(route.points[:, 1])) < 1.5  # along the edge (the clearance factor eases it off)


def nearest_undrivable(route, drivable):
    jj, ii = np.nonzero(~drivable)
    p = route.points
    return float(np.min(np.hypot(p[:, :1] - ii * 0.1, p[:, 1:2] - jj * 0.1)))


def test_the_search_keeps_clear_of_undrivable_ground_and_reports_the_model_energy():
    # a block of undrivable ground whose edge the straight line from start to goal passes 0.2 m off
    drivable = np.ones((41, 61), bool)
    drivable[0:19, 25:35] = False
    terrain = grid_map(np.zeros(drivable.shape), drivable)
    cheap_turns = dataclasses.replace(MODEL, k_turn=0.0, turn_rate=50.0)
    start, goal = (0.5, 2.0), (5.5, 2.0)
    graze = BatteryPlanner(terrain, cheap_turns, clearance_weight=0.0).plan(start, goal, 0.0)
    clear = BatteryPlanner(terrain, cheap_turns).plan(start, goal, 0.0)
    assert nearest_undrivable(graze, drivable) < 0.25
    assert nearest_undrivable(clear, drivable) >= 0.45
    along = clear.planar_length
    assert along > graze.planar_length
    # the reported energy is the model's for the route driven, without the clearance factor
    assert clear.energy_j == pytest.approx(
        float(MODEL.energy(along, 0.0, 0.0, along / MODEL.cruise_speed, 0.05)), rel=0.02
    )


def test_the_cost_factor_rises_on_rough_ground_and_beside_undrivable_ground():
    h = np.zeros((41, 61))
    h[20, 12] = 0.1  # a 10 cm spike: 0.5 grades round it
    drivable = np.ones(h.shape, bool)
    drivable[:, 50:] = False
    f = BatteryPlanner(grid_map(h, drivable), MODEL).cost_factor
    assert f[20, 12] == pytest.approx(2.0)  # the steepest grade within 0.3 m is 0.45 or more
    assert f[20, 30] == pytest.approx(1.0)  # flat, and 2 m from anything
    assert f[20, 49] == pytest.approx(2.0)  # beside undrivable ground
    assert f[0, 30] == pytest.approx(2.0) and f[6, 30] == pytest.approx(1.0)  # the map's edge too
    assert f[20, 44] == pytest.approx(1.0)  # 0.6 m from it: outside the 0.5 m band
    assert 1.0 < f[20, 46] < 2.0
    plain = BatteryPlanner(grid_map(h, drivable), MODEL, clearance_weight=0.0, rough_weight=0.0)
    assert np.all(plain.cost_factor == 1.0)


@pytest.mark.parametrize("kw", [{"clearance_m": 0.0}, {"clearance_weight": -1.0}, {"rough_weight": -0.5}])
def test_bad_cost_settings_are_refused(kw):
    with pytest.raises(ValueError, match="clearance_m > 0"):
        BatteryPlanner(grid_map(np.zeros((5, 5))), MODEL, **kw)
