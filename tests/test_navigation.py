"""Goals at run time: the map file, the navigator (refusals, routes, replans) and the loop with it."""

import json
import math

import numpy as np
import pytest
from test_controller_loop import FixedPolicy, Rover, command

from econav.controller.battery_model import load as load_model
from econav.controller.loop import LoopConfig, OnboardController, Status
from econav.controller.map_file import SurveyMap, load_map, save_map
from econav.controller.navigator import SEEN_DECISIONS, InlinePlanner, Navigator, NavState, PlannerProcess
from econav.controller.route import GOAL_OBS_SIZE
from econav.controller.telemetry import parse_goal
from econav.errors import MapError
from econav.protocol.codec import DriveMode, DriverState, FrameId
from econav.protocol.secoc import DEVELOPMENT_KEY

RADIUS = 0.6


def flat_map(size=10.0, res=0.1, wall=False, ring=False):
    n = round(size / res) + 1
    xs = -size / 2 + np.arange(n) * res
    gx, gy = np.meshgrid(xs, xs)
    ob = np.zeros((n, n), bool)
    if wall:  # a wall across x = 0 from y = -5 to y = 2: routes from west to east go round its top
        ob |= (np.abs(gx) < 0.15) & (gy < 2.0)
    if ring:  # a closed ring round (3, 3): unreachable inside
        r = np.hypot(gx - 3.0, gy - 3.0)
        ob |= (r > 1.3) & (r < 1.5)
    return SurveyMap(np.zeros((n, n)), ob, -size / 2, -size / 2, res, 0.05)


def navigator(m=None):
    m = m or flat_map()
    return Navigator(m, InlinePlanner(m, load_model(), RADIUS, 0.35), RADIUS, 0.35)


# ---- map file --------------------------------------------------------------------------------
def test_map_file_round_trip(tmp_path):
    m = flat_map(wall=True)
    save_map(tmp_path / "m.npz", m)
    back = load_map(tmp_path / "m.npz")
    assert np.array_equal(back.obstacles, m.obstacles) and back.resolution == m.resolution
    assert back.bounds == pytest.approx((-5, 5, -5, 5))


def _write(path, **over):
    n = 11
    data = dict(format=np.array("econav-map"), version=np.array(1), heights=np.zeros((n, n)),
                obstacles=np.zeros((n, n), bool), origin=np.array([0.0, 0.0]), resolution=np.array(0.1),
                rolling_resistance=np.array(0.05))  # fmt: skip
    data.update(over)
    np.savez(path, **{k: v for k, v in data.items() if v is not None})


@pytest.mark.parametrize(
    ("over", "message"),
    [
        ({"heights": None}, "key 'heights' is missing"),
        ({"heights": np.full((11, 11), np.nan)}, "121 non-finite values (first at row 0, column 0)"),
        ({"heights": np.zeros(11)}, "2-D float grid"),
        ({"obstacles": np.zeros((11, 10), bool)}, "bool grid of shape (11, 11)"),
        ({"obstacles": np.zeros((11, 11))}, "bool grid"),
        ({"resolution": np.array(0.0)}, "key 'resolution' is 0.0 m"),
        ({"resolution": np.array([0.1, 0.1])}, "one finite real number"),
        ({"origin": np.array([0.0, np.inf])}, "key 'origin'"),
        ({"format": np.array("other")}, "expected 'econav-map'"),
        ({"version": np.array(2)}, "reads version 1"),
        ({"rolling_resistance": np.array(1.5)}, "[0, 1)"),
        ({"heights": np.array([[object()] * 2] * 2)}, "not a readable .npz map"),
        ({"version": np.array(1.0)}, "(an integer)"),
        ({"origin": np.array([1e8, 0.0])}, "within 1e+07 m of 0"),
        ({"origin": np.array([1.0 + 2j, 0.0])}, "two real numbers"),
        ({"heights": np.full((11, 11), np.longdouble("1e400"))}, "121 non-finite values"),
        ({"resolution": np.array(True)}, "one finite real number"),
        ({"heights": np.zeros((600, 600))}, "holds 2,880,128 bytes"),
    ],
)
def test_a_bad_map_file_is_refused_naming_the_fault(tmp_path, over, message):
    _write(tmp_path / "m.npz", **over)
    with pytest.raises(MapError, match=None) as e:
        load_map(tmp_path / "m.npz")
    assert message in str(e.value)


def test_not_a_map_file(tmp_path):
    import os

    os.mkfifo(tmp_path / "fifo")
    with pytest.raises(MapError, match="not a map file"):
        load_map(tmp_path / "fifo")  # refused, not read (a FIFO would block)
    (tmp_path / "t.npz").write_text("heights")
    with pytest.raises(MapError, match="no zip header"):
        load_map(tmp_path / "t.npz")
    with pytest.raises(MapError, match="no such map file"):
        load_map(tmp_path / "absent.npz")


def test_planner_map_grows_obstacles_by_the_radius():
    m = flat_map(wall=True)
    d = m.planner_map(RADIUS, 0.35).drivable
    j = round((-2.0 + 5) / 0.1)
    row = d[j]
    xs = -5 + np.arange(len(row)) * 0.1
    blocked = xs[~row & (np.abs(xs) < 4.0)]  # (and the map's edge, below)
    assert blocked.min() == pytest.approx(-0.8, abs=0.11) and blocked.max() == pytest.approx(0.8, abs=0.11)


def test_planner_map_keeps_the_footprint_on_the_map():
    d = flat_map().planner_map(RADIUS, 0.35).drivable
    xs = -5 + np.arange(d.shape[1]) * 0.1
    free = xs[d[50]]
    assert free.min() == pytest.approx(-5 + RADIUS, abs=0.06)
    assert free.max() == pytest.approx(5 - RADIUS, abs=0.06)
    assert d[50, 50] and not d[:3].any() and not d[:, -3:].any()
    assert "too near the map's edge" in navigator(flat_map()).set_goal((4.8, 0.0))


# ---- navigator -------------------------------------------------------------------------------
def test_goals_off_the_map_or_on_an_obstacle_are_refused_with_the_reason():
    nav = navigator(flat_map(wall=True))
    assert "outside the map (x -5..5 m, y -5..5 m)" in nav.set_goal((7.0, 0.0))
    assert nav.state is NavState.REFUSED and nav.goal is None and nav.waiting.startswith("goal refused")
    assert "not drivable" in nav.set_goal((0.0, 0.0))
    assert "not finite" in nav.set_goal((math.nan, 0.0))


def test_the_guard_acts_only_while_following_and_turns_a_drive_into_the_wall_into_a_spin():
    from econav.controller.guard import LEFT_SPIN, RIGHT_SPIN

    nav = navigator(flat_map(wall=True))
    assert nav.guarded(0, -0.9, -2.0, 0.0) == 0  # no goal, no route: nothing to guard
    assert nav.set_goal((3.0, -2.0)) is None
    nav.update(-3.0, -2.0, 0.0)  # submits
    nav.update(-3.0, -2.0, 0.0)  # takes the answer
    assert nav.state is NavState.FOLLOWING
    nav.update(-0.9, -2.0, 0.0)  # on the route, facing the wall 0.6 m ahead; the route turns north
    assert nav.guarded(0, -0.9, -2.0, 0.0) == LEFT_SPIN
    assert nav.guarded(0, -0.9, -2.0, math.pi / 2) == 0  # along it
    assert nav.guarded(RIGHT_SPIN, -0.9, -2.0, 0.0) == RIGHT_SPIN
    assert nav.guard.replaced == 1
    # a recovery step, where the rover is stuck, is driven instead and is not the guard's
    nav.recovery.update = lambda *a: RIGHT_SPIN  # type: ignore[method-assign]
    assert nav.drive(0, -0.9, -2.0, 0.0, 0, (2.0, 2.0)) == RIGHT_SPIN and nav.guard.replaced == 1


def test_an_unreachable_goal_is_refused_by_the_planner():
    nav = navigator(flat_map(ring=True))
    assert nav.set_goal((3.0, 3.0)) is None and nav.state is NavState.PLANNING
    nav.update(-3.0, -3.0, 0.0)  # submits
    nav.update(-3.0, -3.0, 0.0)  # takes the answer
    assert nav.state is NavState.REFUSED and "no drivable route" in nav.refusal and nav.goal is None


def test_a_route_round_the_wall_then_a_replan_when_the_rover_strays():
    nav = navigator(flat_map(wall=True))
    nav.set_goal((3.0, -3.0))
    nav.update(-3.0, -3.0, 0.0)
    nav.update(-3.0, -3.0, 0.0)
    assert nav.state is NavState.FOLLOWING and nav.plans == 1 and nav.waiting is None
    assert nav.route.points[:, 1].max() > 2.0  # over the wall's end
    assert nav.features(-3.0, -3.0, 0.0).shape == (GOAL_OBS_SIZE - 8,)
    nav.update(-1.5, -4.5, 0.0)  # more than STRAY_M from the route
    assert nav.replans == {"strayed": 1} and nav.state is NavState.PLANNING
    nav.update(-1.5, -4.5, 0.0)
    nav.update(-1.5, -4.5, 0.0)
    assert nav.state is NavState.FOLLOWING and nav.plans == 2


def test_an_obstacle_the_map_lacks_is_marked_and_routed_round():
    nav = navigator()
    nav.set_goal((4.0, 0.0))
    for _ in range(2):
        nav.update(-4.0, 0.0, 0.0)
    assert nav.state is NavState.FOLLOWING
    straight = nav.route.points.copy()
    assert np.abs(straight[:, 1]).max() < 0.3
    for i in range(SEEN_DECISIONS):  # a boulder 0.8 m ahead on the route, seen by both sensors
        nav.update(-2.0, 0.0, 0.0, (0.8, 0.8))
        assert nav.replans == ({} if i < SEEN_DECISIONS - 1 else {"obstacle": 1})
    assert nav.marks[0] == pytest.approx((-2.0 + 0.21 + 0.8, 0.12), abs=0.01)
    nav.update(-2.0, 0.0, 0.0, (2.0, 2.0))
    nav.update(-2.0, 0.0, 0.0, (2.0, 2.0))
    assert nav.state is NavState.FOLLOWING
    d = np.hypot(nav.route.points[:, 0] - nav.marks[0][0], nav.route.points[:, 1] - nav.marks[0][1])
    assert d.min() > RADIUS  # round the marked boulder
    assert nav.set_goal(nav.marks[0]) is None  # the map lets the rover stand there: the planner judges
    nav.update(-2.0, 0.0, 0.0, (2.0, 2.0))
    nav.update(-2.0, 0.0, 0.0, (2.0, 2.0))
    assert nav.state is NavState.REFUSED
    assert "an obstacle the map lacks, seen at (-0.99, 0.12), covers the goal" in nav.refusal


def test_a_goal_a_mark_covers_moves_to_the_nearest_ground_within_the_goal_radius():
    from econav.controller.navigator import GOAL_SNAP_M, MARK_RADIUS_M

    assert LoopConfig(goal=None).goal_radius > GOAL_SNAP_M  # the route's end counts as the goal
    nav = navigator()
    goal = (3.7, 0.0)
    nav.set_goal(goal)
    nav.update(2.0, 0.0, 0.0)
    nav.update(2.0, 0.0, 0.0)
    for _ in range(SEEN_DECISIONS):  # a boulder 1 m ahead: its mark lies 0.5 m from the goal
        nav.update(2.0, 0.0, 0.0, (1.0, 1.0))
    assert nav.replans == {"obstacle": 1}
    mark = nav.marks[0]
    assert math.dist(mark, goal) == pytest.approx(0.5, abs=0.02)
    nav.update(2.0, 0.0, 0.0, (2.0, 2.0))
    nav.update(2.0, 0.0, 0.0, (2.0, 2.0))
    assert nav.state is NavState.FOLLOWING and nav.goal == goal
    end = nav.route.points[-1]
    assert math.dist(end, goal) <= GOAL_SNAP_M
    assert math.dist(end, mark) > MARK_RADIUS_M + RADIUS  # where the rover may stand


def test_range_hits_beside_the_route_or_on_known_obstacles_change_nothing():
    nav = navigator()
    nav.set_goal((4.0, 0.0))
    nav.update(-4.0, 0.0, 0.0)
    nav.update(-4.0, 0.0, 0.0)
    for _ in range(5):  # facing north, off the route: the hits lie 1 m north of it
        nav.update(-2.0, 0.0, math.pi / 2, (1.0, 1.0))
    assert nav.replans == {} and nav.marks == []


def test_the_planner_process_answers_without_blocking():
    m = flat_map()
    planner = PlannerProcess(m, load_model(), RADIUS, 0.35)
    nav = Navigator(m, planner, RADIUS, 0.35)
    try:
        nav.set_goal((4.0, 0.0))
        nav.update(-4.0, 0.0, 0.0)
        for _ in range(500):
            nav.update(-4.0, 0.0, 0.0)
            if nav.state is NavState.FOLLOWING:
                break
            import time

            time.sleep(0.01)
        assert nav.state is NavState.FOLLOWING
    finally:
        nav.close()


def test_a_waiting_planner_process_answers_at_the_first_poll_after_the_request():
    m = flat_map()
    with pytest.raises(ValueError, match="wait_s"):
        PlannerProcess(m, load_model(), RADIUS, 0.35, wait_s=-1.0)
    planner = PlannerProcess(m, load_model(), RADIUS, 0.35, wait_s=30.0)
    nav = Navigator(m, planner, RADIUS, 0.35)
    try:
        assert planner.poll() is None  # nothing asked: no wait
        nav.set_goal((4.0, 0.0))
        nav.update(-4.0, 0.0, 0.0)  # submits (the child process is still starting)
        assert nav.state is NavState.PLANNING
        nav.update(-4.0, 0.0, 0.0)  # waits for the answer
        assert nav.state is NavState.FOLLOWING and nav.plans == 1
        # a request superseded by another: both answers come at the next decision, the last one used
        nav.set_goal((4.0, 2.0))
        nav.update(-4.0, 0.0, 0.0)
        nav.set_goal((4.0, -2.0))
        nav.update(-4.0, 0.0, 0.0)  # takes the first answer (stale), then submits the second
        nav.update(-4.0, 0.0, 0.0)
        assert nav.state is NavState.FOLLOWING and nav.plans == 2
        assert np.allclose(nav.route.points[-1], (4.0, -2.0), atol=0.15)
        assert planner.poll() is None
    finally:
        nav.close()


def test_a_planner_that_dies_or_hangs_leaves_the_rover_stopped_saying_so():
    import os
    import signal

    m = flat_map()
    for how in ("dies", "hangs"):
        planner = PlannerProcess(m, load_model(), RADIUS, 0.35, wait_s=0.5)
        nav = Navigator(m, planner, RADIUS, 0.35)
        try:
            nav.set_goal((4.0, 0.0))
            nav.update(-4.0, 0.0, 0.0)
            nav.update(-4.0, 0.0, 0.0)
            assert nav.state is NavState.FOLLOWING  # it worked
            if how == "dies":
                planner._proc.kill()
                planner._proc.join(timeout=5.0)
                want = "the planner process died"
            else:
                os.kill(planner.pid, signal.SIGSTOP)
                want = "the planner process gave no route within 0.5 s"
            nav.set_goal((4.0, 2.0))
            for _ in range(3):
                nav.update(-4.0, 0.0, 0.0)
            assert nav.state is NavState.REFUSED and want in nav.refusal, (how, nav.refusal)
            assert nav.waiting is not None and want in nav.waiting
            assert nav.set_goal((4.0, -2.0)) == nav.failure  # no planner: every later goal refused
            asked: list[int] = []

            def ask(asked: list[int] = asked) -> None:
                asked.append(1)

            real_poll, planner.poll = planner.poll, ask  # type: ignore[method-assign,assignment]
            nav.update(-4.0, 0.0, 0.0)
            assert nav.state is NavState.REFUSED and asked == []  # the planner is not waited for again
            planner.poll = real_poll  # type: ignore[method-assign]
        finally:
            nav.close()  # a stopped child is killed
            assert not planner._proc.is_alive()


def test_a_fault_in_one_request_refuses_that_goal_and_the_planner_serves_on(monkeypatch):
    import multiprocessing
    import threading

    from econav.controller import navigator as navmod

    def broken(self, req):
        raise ValueError("a lattice it cannot handle")

    monkeypatch.setattr(navmod._Solver, "answer", broken)
    ours, theirs = multiprocessing.Pipe()
    server = threading.Thread(target=navmod._serve, args=(theirs, (flat_map(), load_model(), RADIUS, 0.35)))
    server.start()
    for request in (1, 2):
        ours.send(navmod.PlanRequest(request, (-4.0, 0.0), 0.0, (4.0, 0.0), ()))
        answer = ours.recv()
        assert answer.request == request and answer.points is None
        assert "the planner failed: ValueError('a lattice it cannot handle')" in answer.reason
    ours.close()
    server.join(timeout=5.0)
    assert not server.is_alive()


def test_a_reset_or_closed_planner_pipe_is_a_planner_error():
    from econav.errors import PlannerError

    planner = PlannerProcess(flat_map(), load_model(), RADIUS, 0.35)
    real = planner._conn
    try:

        class Reset:
            def poll(self, timeout=0.0):
                return True

            def recv(self):
                raise ConnectionResetError(104, "Connection reset by peer")

        planner._conn = Reset()  # type: ignore[assignment]
        with pytest.raises(PlannerError, match="the planner process died"):
            planner.poll()
    finally:
        planner._conn = real
        planner.close()
    with pytest.raises(PlannerError):  # after close: the handle is closed
        planner.poll()


# ---- the loop --------------------------------------------------------------------------------
def test_the_loop_waits_for_a_goal_and_a_route_then_drives_with_the_goal_state():
    m = flat_map()
    policy = FixedPolicy(0)
    nav = navigator(m)
    c = OnboardController(policy, DEVELOPMENT_KEY, LoopConfig(goal=None), navigator=nav)
    rover = Rover(c, x=-4.0)
    outs = [rover.step() for _ in range(30)]
    assert command(outs[-1])[0] is DriveMode.STOP and c.reason == "no goal" and policy.states == []
    c.request_goal(4.0, 0.0)
    outs = [rover.step(0.3) for _ in range(30)]
    assert c.status is Status.DRIVING and command(outs[-1])[0] is DriveMode.ENABLE
    assert policy.states[-1].shape == (GOAL_OBS_SIZE,)
    tel = outs[-1].telemetry["navigation"]
    assert tel["state"] == "following" and tel["requested"] == (4.0, 0.0) and tel["route_length_m"] > 7
    c.request_goal(40.0, 0.0)  # off the map: refused, the rover stops and says why
    out = rover.step(0.3)
    assert command(out)[0] is DriveMode.STOP and "outside the map" in c.reason


def test_a_controller_needs_either_a_goal_or_a_navigator():
    with pytest.raises(ValueError, match="either a goal"):
        OnboardController(FixedPolicy(), DEVELOPMENT_KEY, LoopConfig(goal=None))
    c = OnboardController(FixedPolicy(), DEVELOPMENT_KEY, LoopConfig(goal=(1.0, 1.0)))
    with pytest.raises(ValueError, match="takes no goals"):
        c.request_goal(1.0, 2.0)


@pytest.mark.parametrize(
    ("payload", "message"),
    [
        (b"x" * 300, "at most 256"),
        (b"\xff", "not UTF-8 JSON"),
        (b"[1, 2]", '{"x": X, "y": Y}'),
        (b'{"x": 1}', '{"x": X, "y": Y}'),
        (b'{"x": true, "y": 1}', "goal x must be a finite number"),
        (b'{"x": 1, "y": "2"}', "goal y must be a finite number"),
        (b'{"x": 1e999, "y": 2}', "finite"),
    ],
)
def test_a_bad_goal_payload_is_refused_naming_the_fault(payload, message):
    with pytest.raises(ValueError) as e:
        parse_goal(payload)
    assert message in str(e.value)
    assert parse_goal(json.dumps({"x": 1, "y": -2.5}).encode()) == (1.0, -2.5)


def test_a_start_on_a_grown_rim_plans_from_the_nearest_drivable_point():
    nav = navigator(flat_map(wall=True))
    nav.set_goal((3.0, -3.0))
    nav.update(-0.5, -4.0, 0.0)  # 0.5 m from the wall: inside its grown rim
    nav.update(-0.5, -4.0, 0.0)
    assert nav.state is NavState.FOLLOWING
    assert nav.route.points[0] == pytest.approx((-0.5, -4.0))  # from where the rover is
    assert np.hypot(nav.route.points[:, 0] + 0.8, nav.route.points[:, 1] + 4.0).min() < 0.11  # via the rim
    nav2 = navigator(flat_map(wall=True))
    nav2.set_goal((3.0, -3.0))
    nav2.update(0.0, -4.0, 0.0)  # inside the wall: 0.85 m to drivable ground, within SNAP_M
    nav2.update(0.0, -4.0, 0.0)
    assert nav2.state is NavState.FOLLOWING


def test_a_start_that_snaps_onto_the_goal_gives_a_route_from_where_the_rover_is():
    res = 0.1
    x = np.arange(100) * res
    heights = np.tile(np.clip(x - 5.0, 0, 1.6) * 0.6, (100, 1))  # 60 % grade for x in 5..6.6
    m = SurveyMap(heights, np.zeros((100, 100), bool), 0.0, 0.0, res, 0.05)
    nav = navigator(m)
    d = nav._drivable[50]
    goal = (float(x[~d & (x > 2.0)].min() - res), 5.0)  # the drivable point nearest the slope
    assert nav.set_goal(goal) is None
    nav.update(goal[0] + 0.8, 5.0, 0.0)  # on the slope, 0.8 m from the goal: snaps onto it
    nav.update(goal[0] + 0.8, 5.0, 0.0)
    assert nav.state is NavState.FOLLOWING and nav.route.points[0] == pytest.approx((goal[0] + 0.8, 5.0))


def test_a_pose_beyond_any_float_changes_nothing():
    nav = navigator()
    nav.set_goal((4.0, 0.0))
    nav.update(-4.0, 0.0, 0.0)
    nav.update(-4.0, 0.0, 0.0)
    nav.update(1e308, 0.0, 0.0)  # far outside: a replan that the planner refuses, no exception
    nav.update(1e308, 0.0, 0.0)
    nav.update(2.0, 2.0, math.inf, (0.5, 0.5))
    assert nav.state in (NavState.REFUSED, NavState.PLANNING, NavState.FOLLOWING)


def test_a_stalled_rover_is_driven_free_and_the_telemetry_says_so():
    m = flat_map()
    c = OnboardController(FixedPolicy(0), DEVELOPMENT_KEY, LoopConfig(goal=None), navigator=navigator(m))
    rover = Rover(c, x=-4.0)
    c.request_goal(4.0, 0.0)
    outs = [rover.step(0.3) for _ in range(100)]  # planned, driving, moving
    assert {command(o)[1:] for o in outs[-20:]} == {(command(outs[-1])[1],) * 2}  # forward, both sides
    assert outs[-1].telemetry["navigation"]["recoveries"] == 0
    stuck = []
    for _ in range(200):  # wheels commanded, the rover stays put: stuck
        out = rover.step(0.0)
        stuck.append((command(out), out.telemetry["navigation"]))  # telemetry is made when read
    # the 3 s window held the last 0.24 m of motion: stuck after 2.2 s at rest
    assert all(nav["recoveries"] == 0 and not nav["recovering"] for _, nav in stuck[:100])
    spins = [
        i for i, ((mode, left, right), _) in enumerate(stuck) if mode is DriveMode.ENABLE and left == -right
    ]
    assert spins and spins[0] >= 100, "no recovery manoeuvre was commanded, or one came too soon"
    rock = spins[:30]  # the first manoeuvre: 3 decisions one way, 3 the other, 5 cycles each
    assert rock == list(range(spins[0], spins[0] + 30)) and stuck[rock[0]][0][1] == -stuck[rock[-1]][0][1]
    assert all(stuck[i][1]["recovering"] for i in rock[:-5])
    assert stuck[-1][1]["recoveries"] == 1 and c.status is Status.DRIVING  # the next window: 3 s more


def test_no_recovery_spin_beside_an_obstacle():
    m = flat_map(wall=True)  # the wall at x = 0 up to y = 2
    nav = navigator(m)
    nav.set_goal((3.0, 4.0))
    for _ in range(2):
        nav.update(-0.45, 2.3, math.pi / 2)
    assert nav.state is NavState.FOLLOWING
    # stuck 0.4 m from the wall's top end, facing away from it: no room to spin, room ahead
    actions = [nav.recover(-0.45, 2.3, math.pi / 2, 3, (2.0, 2.0)) for _ in range(60)]
    assert {a for a in actions if a is not None} == {0}
    # facing it: neither
    actions = [nav.recover(-0.45, 2.3, -0.6, 3, (2.0, 2.0)) for _ in range(60)]
    assert actions == [None] * 60
    # in the open: a rock first
    nav = navigator(m)
    nav.set_goal((3.0, 3.0))
    for _ in range(2):
        nav.update(-3.0, 4.0, 0.0)
    actions = [nav.recover(-3.0, 4.0, 0.0, 3, (2.0, 2.0)) for _ in range(31)]
    assert actions[29] in (2, 4) and actions[:29] == [None] * 29


def test_a_rover_not_driving_is_not_stuck_and_a_stop_ends_a_manoeuvre():
    nav = navigator(flat_map())
    c = OnboardController(FixedPolicy(0), DEVELOPMENT_KEY, LoopConfig(goal=None), navigator=nav)
    rover = Rover(c, x=-4.0)
    rover.driver_state = DriverState.DISABLED  # commanded to enable, never enabled: wheels still
    c.request_goal(4.0, 0.0)
    for _ in range(400):
        out = rover.step(0.0)
        assert out.telemetry["navigation"]["recoveries"] == 0
    rover.driver_state = DriverState.ENABLED
    for _ in range(100):  # 2 s: less than a stuck window since it could drive
        out = rover.step(0.0)
        assert command(out)[1] == command(out)[2] and out.telemetry["navigation"]["recoveries"] == 0
    while not out.telemetry["navigation"]["recovering"]:
        out = rover.step(0.0)
    rover.silent.add(FrameId.RANGE)  # the range sensors fall silent mid-manoeuvre: a stop
    for k in range(100):
        out = rover.step(0.0)
        if command(out)[0] is DriveMode.STOP:
            assert not out.telemetry["navigation"]["recovering"], k
    assert command(out)[0] is DriveMode.STOP
    assert nav.recover(-4.0, 0.0, math.inf, 0, (2.0, 2.0)) is None  # a pose that is not finite
    rover.silent.clear()
    for _ in range(50):  # back: the policy drives, nothing of the old manoeuvre is left
        out = rover.step(0.0)
        assert not out.telemetry["navigation"]["recovering"]
    assert command(out)[0] is DriveMode.ENABLE and command(out)[1] == command(out)[2] > 0


def _stall(nav, x, y, heading):
    """Decisions at a standstill, driving forward, until the navigator replans: their count."""
    for n in range(1, 400):
        nav.update(x, y, heading, (2.0, 2.0))
        if nav.state is not NavState.FOLLOWING:
            return n
        nav.drive(0, x, y, heading, 0, (2.0, 2.0))
    raise AssertionError("no replan")


def test_ground_the_rover_keeps_stalling_on_is_marked_for_the_planner_and_routed_round():
    from econav.controller.navigator import MARK_RADIUS_M, STALL_AHEAD_M, STALL_ATTEMPTS

    nav = navigator()
    nav.set_goal((4.0, 0.0))
    for _ in range(2):
        nav.update(-2.0, 0.0, 0.0)
    assert np.abs(nav.route.points[:, 1]).max() < 0.3  # straight along y = 0
    n = _stall(nav, -2.0, 0.0, 0.0)
    assert nav.recovery.manoeuvres == STALL_ATTEMPTS + 1 and n > 4 * 30  # 3 s windows between them
    assert nav.replans == {"stuck": 1}
    assert nav.marks == [pytest.approx((-2.0 + STALL_AHEAD_M, 0.0), abs=0.06)]
    assert nav.room.marks == [] and np.array_equal(nav._drivable, nav._map_drivable)  # bad ground
    nav.update(-2.0, 0.0, 0.0, (2.0, 2.0))
    nav.update(-2.0, 0.0, 0.0, (2.0, 2.0))
    assert nav.state is NavState.FOLLOWING and nav.recovery.started_near(1.0) == 0
    pts = nav.route.points
    d = np.hypot(pts[:, 0] - nav.marks[0][0], pts[:, 1] - nav.marks[0][1])
    planned = np.hypot(pts[:, 0] + 2.0, pts[:, 1]) > 0.45  # beyond the snap off the mark's rim
    assert d[planned].min() > MARK_RADIUS_M + RADIUS and np.abs(pts[:, 1]).max() > 0.8  # round it


def test_a_stall_mark_that_cuts_the_goal_off_is_dropped_and_the_rover_drives_on():
    n = 101
    xs = -5.0 + np.arange(n) * 0.1
    gx, gy = np.meshgrid(xs, xs)
    ob = (np.abs(gx) < 0.15) & (np.abs(gy) > 0.8)  # a wall across x = 0 with a 1.6 m gap at y = 0
    nav = navigator(SurveyMap(np.zeros((n, n)), ob, -5.0, -5.0, 0.1, 0.05))
    nav.set_goal((3.0, 0.0))
    for _ in range(2):
        nav.update(-0.7, 0.0, 0.0)
    assert nav.state is NavState.FOLLOWING
    _stall(nav, -0.7, 0.0, 0.0)  # the mark 0.5 m ahead lies in the gap: no route is left
    assert nav.replans == {"stuck": 1}
    for _ in range(4):
        nav.update(-0.7, 0.0, 0.0, (2.0, 2.0))
    assert nav.state is NavState.FOLLOWING and nav.marks == [] and nav.refusal == ""
    for _ in range(300):  # stalling there again: the manoeuvres alone, no mark and replan again
        nav.update(-0.7, 0.0, 0.0, (2.0, 2.0))
        nav.drive(0, -0.7, 0.0, 0.0, 0, (2.0, 2.0))
    assert nav.recovery.started_near(1.0) > 4 and nav.replans == {"stuck": 1}
    assert nav.state is NavState.FOLLOWING


def test_a_new_goal_forgets_the_last_goals_stall_marks():
    nav = navigator()
    nav.set_goal((4.0, 0.0))
    for _ in range(2):
        nav.update(-2.0, 0.0, 0.0)
    _stall(nav, -2.0, 0.0, 0.0)
    stall = nav.marks[0]
    assert nav.set_goal(stall) is None  # bad ground on the last route, not an obstacle
    for _ in range(2):
        nav.update(-3.0, 0.0, 0.0, (2.0, 2.0))
    assert nav.state is NavState.FOLLOWING and nav.marks == []
    assert math.dist(nav.route.points[-1], stall) < 0.01


def test_a_refused_goal_takes_no_route_still_coming_for_the_one_before():
    nav = navigator(flat_map(wall=True))
    nav.set_goal((3.0, -3.0))
    nav.update(-3.0, -3.0, 0.0)  # submits; the inline planner's answer waits to be polled
    assert "not drivable" in nav.set_goal((0.0, 0.0))
    nav.update(-3.0, -3.0, 0.0)
    assert nav.state is NavState.REFUSED and nav.route is None and nav.goal is None
    assert nav.set_goal((3.0, 3.0)) is None
    nav.update(-3.0, -3.0, 0.0)  # the first answer now is stale too
    assert nav.state is NavState.PLANNING
    nav.update(-3.0, -3.0, 0.0)
    assert nav.state is NavState.FOLLOWING and math.dist(nav.route.points[-1], (3.0, 3.0)) < 0.01


@pytest.mark.parametrize(("res", "mark_at"), [(0.1, (0.35, math.pi / 2)), (0.25, (0.4, math.pi / 4))])
def test_a_goal_off_the_grid_under_a_mark_ends_its_route_within_the_snap_of_the_goal_itself(res, mark_at):
    from econav.controller.navigator import GOAL_SNAP_M

    # half a grid spacing off the grid: measured from the goal's grid point instead, the nearest
    # drivable point for ``mark_at`` lies 0.45 m (0.1 m grid) and 0.53 m (0.25 m) from the goal
    goal = (3.0 + res / 2 - 1e-3, res / 2 - 1e-3)
    followed = 0
    for d, angle in [mark_at, (0.55, 0.0), (0.55, math.pi)]:
        nav = navigator(flat_map(res=res))
        nav.set_goal(goal)
        for _ in range(2):
            nav.update(-3.0, 0.0, 0.0)
        nav.marks.append((goal[0] + d * math.cos(angle), goal[1] + d * math.sin(angle)))
        nav._replan("obstacle")
        for _ in range(2):
            nav.update(-3.0, 0.0, 0.0)
        if nav.state is NavState.FOLLOWING:
            assert math.dist(nav.route.points[-1], goal) <= GOAL_SNAP_M
            followed += 1
        else:
            assert nav.state is NavState.REFUSED and "covers the goal" in nav.refusal
    assert followed >= 1
