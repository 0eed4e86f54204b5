import math

import numpy as np
import pytest

from econav.controller.energy import ETA_US, segment_energies
from econav.errors import NoRouteError
from econav.firmware_sim.world import Obstacle, World
from econav.training.oracle import KING, build_graph, plan


def grid_world(heights, obstacles=(), start=(0.0, 0.0), goal=(1.0, 0.0), res=0.1):
    h = np.asarray(heights, dtype=float)
    return World("test", 0, h, res, 0.0, 0.0, tuple(obstacles), start, goal)


def test_flat_ground_route_is_free_and_straight():
    w = grid_world(np.zeros((11, 21)), start=(0.0, 0.5), goal=(2.0, 0.5))
    r = plan(w)
    assert r.min_energy.energy == 0.0
    assert r.shortest.length == pytest.approx(2.0)
    assert r.min_energy.length == pytest.approx(2.0)  # the tie-break picks the shortest free route


def test_knight_moves_beat_the_king_only_grid():
    w = grid_world(np.zeros((11, 21)), start=(0.0, 0.0), goal=(2.0, 1.0))
    exact = math.hypot(2.0, 1.0)
    assert plan(w).shortest.length == pytest.approx(exact)
    king = plan(w, neighbours=KING).shortest.length
    assert king == pytest.approx(1.0 * math.sqrt(2) + 1.0)
    assert king > exact


def test_min_energy_goes_around_a_hill_the_shortest_crosses_it():
    # a 0.3 m ridge at x = 2 m with 25 % flanks, spanning y < 3 m; level ground beyond
    h = np.zeros((41, 41))
    xs = np.arange(41) * 0.1
    h[:30, :] = np.clip(0.3 - 0.25 * np.abs(xs - 2.0), 0, None)[None, :]
    w = grid_world(h, start=(0.0, 0.5), goal=(4.0, 0.5))
    r = plan(w)
    assert r.min_energy.energy == pytest.approx(0.0, abs=1e-12)  # the detour is level everywhere
    assert r.min_energy.points[:, 1].max() >= 3.0  # round the end of the ridge
    assert r.shortest.points[:, 1].max() == pytest.approx(0.5)  # straight over the top
    assert r.shortest.length == pytest.approx(2 * math.hypot(1.2, 0.3) + 1.6)
    climb = segment_energies(np.array([[0.8, 0, 0], [2.0, 0, 0.3]])).total_energy
    descent = segment_energies(np.array([[2.0, 0, 0.3], [3.2, 0, 0]])).total_energy
    assert r.shortest.energy == pytest.approx(climb + descent)


def test_obstacles_are_inflated_by_the_rover_radius():
    w = grid_world(np.zeros((41, 41)), [Obstacle(2.0, 2.0, 0.2, 1.0)], start=(0.0, 2.0), goal=(4.0, 2.0))
    r = plan(w)
    clearance = np.hypot(r.shortest.points[:, 0] - 2.0, r.shortest.points[:, 1] - 2.0).min()
    assert clearance > 0.2 + 0.35


def test_too_steep_slopes_are_excluded():
    # a 0.2 m step up between two columns: every crossing edge exceeds 35 % grade
    h = np.zeros((11, 21))
    h[:, 11:] = 0.2
    w = grid_world(h, start=(0.0, 0.5), goal=(2.0, 0.5))
    with pytest.raises(NoRouteError, match="no drivable route"):
        plan(w)


def test_start_inside_an_obstacle_is_refused():
    w = grid_world(np.zeros((11, 21)), [Obstacle(0.0, 0.5, 0.3, 1.0)], start=(0.0, 0.5), goal=(2.0, 0.5))
    with pytest.raises(NoRouteError, match="start is not drivable"):
        plan(w)


def test_climbing_a_ramp_costs_at_least_the_height_lower_bound():
    # E per metre of height is (beta/sin beta) * eta_us / (pi/4) >= eta_us / (pi/4)
    xs = np.arange(31) * 0.1
    h = np.tile(0.3 * xs, (31, 1))  # 30 % grade along x
    w = grid_world(h, start=(0.0, 1.5), goal=(3.0, 1.5))
    r = plan(w)
    rise = 0.9
    lower = rise * ETA_US / (math.pi / 4)
    straight = segment_energies(np.array([[0, 1.5, 0], [3.0, 1.5, 0.9]])).total_energy
    assert lower <= r.min_energy.energy <= straight + 1e-9


def test_dijkstra_matches_brute_force_on_a_small_random_grid():
    rng = np.random.default_rng(7)
    h = rng.uniform(0, 0.05, (6, 6))
    w = grid_world(h, start=(0.0, 0.0), goal=(0.5, 0.5))
    g = build_graph(w)
    # Bellman-Ford over the same edges, independent of scipy
    dist = np.full(g.n_nodes, np.inf)
    dist[0] = 0.0
    cost = g.energy + 1e-6 * g.length
    for _ in range(g.n_nodes):
        cand = dist[g.src] + cost
        np.minimum.at(dist, g.dst, cand)
    goal_node = 5 * 6 + 5
    r = plan(w)
    assert r.min_energy.energy == pytest.approx(dist[goal_node] - 1e-6 * r.min_energy.length, abs=1e-9)


@pytest.mark.parametrize("kind", ["desert", "forest", "rocky"])
def test_default_worlds_have_routes_and_energy_beats_shortest(kind):
    from econav.firmware_sim.worldgen import make_world

    r = plan(make_world(kind))
    assert r.min_energy.energy <= r.shortest.energy
    assert r.shortest.length <= r.min_energy.length
    assert 14.0 < r.shortest.length < 18.0


def test_cost_to_go_is_zero_at_the_goal_and_bounded_by_the_routes():
    from econav.firmware_sim.worldgen import make_world
    from econav.training.oracle import cost_to_go

    world = make_world("desert")
    field = cost_to_go(world, length_cost=0.1)
    routes = plan(world)
    assert field.at(*world.goal) == pytest.approx(0.0, abs=1e-9)
    assert np.all(np.isfinite(field.values))
    start = field.at(*world.start)
    # the cheapest E + 0.1 D is no dearer than either route priced so, and at least the least energy
    for r in (routes.min_energy, routes.shortest):
        assert start <= r.energy + 0.1 * r.length + 1e-6
    assert start >= routes.min_energy.energy - 1e-6
    # cells with no route (obstacles) rise above their drivable neighbours
    blocked = world.obstacle_mask(inflate=0.5)
    assert field.values[blocked].mean() > field.values[~blocked].min()


def test_cost_to_go_route_follows_its_own_costs_and_a_clearance_price_widens_the_berth():
    from econav.training.oracle import cost_to_go

    # a post just below the straight line: the plain field's route grazes its grown edge, a
    # clearance price pushes the route further away at the cost of a longer detour
    w = grid_world(np.zeros((41, 61)), [Obstacle(3.0, 1.9, 0.2, 1.0)], start=(0.5, 2.0), goal=(5.5, 2.0))
    plain = cost_to_go(w, length_cost=1.0)
    wide = cost_to_go(w, length_cost=1.0, clearance_m=0.6, clearance_cost=4.0)
    berth = {}
    for name, f in (("plain", plain), ("wide", wide)):
        pts = f.route(w.start)
        assert np.allclose(pts[0], w.start) and np.allclose(pts[-1], w.goal)
        steps = np.hypot(*np.diff(pts, axis=0).T)
        assert steps.max() <= 0.1 * math.sqrt(5) + 1e-9  # 16-neighbourhood (knight moves)
        # the field falls along its own route: each node's cost to go exceeds the next one's
        vals = [f.at(*p) for p in pts]
        assert np.all(np.diff(vals) < 0)
        berth[name] = np.hypot(pts[:, 0] - 3.0, pts[:, 1] - 1.9).min()
    assert berth["plain"] < 0.2 + 0.35 + 0.15
    assert berth["wide"] > berth["plain"] + 0.2
    with pytest.raises(ValueError, match="clearance"):
        cost_to_go(w, clearance_m=-1.0)
