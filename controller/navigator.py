"""Goals at run time: the onboard planner server and the route a goal-conditioned policy follows.

The :class:`Navigator` owns the terrain map, the current goal and the route. A goal is refused
with the reason when it lies outside the map or on ground the rover may not stand on
(:meth:`Navigator.set_goal`), or when no route reaches it (the planner's answer). Planning runs
outside the 50 Hz cycle: in a child process (:class:`PlannerProcess`; scipy's Dijkstra holds
the GIL for 0.3 s on a 20 m map and 2 s on a 50 m one), or inline for tests
(:class:`InlinePlanner`). The cycle only sends requests and polls for answers.

It replans from the rover's pose when

* the rover strays more than STRAY_M from its route (:data:`econav.controller.route.STRAY_M`), or
* a range sensor sees, SEEN_DECISIONS decisions running, something within SEEN_M ahead that
  the map lacks on the route's next ROUTE_AHEAD_M: a hit on map ground the planner counts as
  free, within the rover's footprint of the route, and not the terrain itself rising into the
  ray. The hit is marked on the map as an obstacle of radius MARK_RADIUS_M before the replan.
  Where a mark covers the goal, the route ends on the nearest ground the rover may stand on
  within GOAL_SNAP_M of it (farther: the goal is refused, naming the mark), or
* the recovery's manoeuvres left the rover stuck STALL_ATTEMPTS times at about one place
  (within STALL_SPAN_M of route progress) and it stalls again: the route point STALL_AHEAD_M
  ahead is marked for the planner as an obstacle's hit is (the ground there wedges the wheels;
  on the rocky kind a hollow of the roughness) and the route replanned round it. It is bad
  ground, not an obstacle: the guard and the manoeuvres ignore it; where it cuts the goal off it
  is dropped, the rover drives on and no stall is marked near it again for this goal; a new
  goal starts with none.

While it has no route (no goal yet, planning, refused) :attr:`Navigator.waiting` says why, and
the controller keeps the rover stopped. A planner that dies, or that a waiting
:class:`PlannerProcess` finds hung, refuses the goal and every later one with the fault
(:attr:`Navigator.failure`). While it follows one, :meth:`Navigator.guarded` keeps the
policy from driving into an obstacle it knows of (:mod:`econav.controller.guard`) and
:meth:`Navigator.recover` drives a stuck rover free (:mod:`econav.controller.recovery`), where
the map, the marks and the range sensors leave room. numpy/scipy only.
"""

from __future__ import annotations

import enum
import math
import multiprocessing
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from multiprocessing.connection import Connection
from typing import Any, Final, Protocol

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from econav.controller.battery_model import BatteryModel
from econav.controller.guard import Guard
from econav.controller.map_file import SurveyMap
from econav.controller.planner import BatteryPlanner
from econav.controller.recovery import Recovery, Room, recover_on_route
from econav.controller.route import STRAY_M, RouteProgress, goal_features
from econav.controller.terrain_map import bilinear
from econav.errors import NoRouteError, PlannerError
from econav.protocol.vehicle import RANGE_SENSORS

SEEN_M: Final = 1.2
"""Range reading below which a hit may be an obstacle the map lacks [m]."""
SEEN_DECISIONS: Final = 3
"""Decisions in a row a range sensor must see such a hit before the rover replans."""
ROUTE_AHEAD_M: Final = 3.0
"""Length of the route ahead that an unmapped obstacle must block [m]."""
MAX_MARKS: Final = 20
"""Marks (obstacles the map lacks, stalls) that one goal may meet; the next one refuses the goal
(a map this wrong, or range readings this hostile, is no ground to drive on)."""
MARK_RADIUS_M: Final = 0.2
"""Radius of the obstacle marked on the map at an unmapped hit [m]."""
STALL_ATTEMPTS: Final = 3
"""Recovery manoeuvres at about one place (within STALL_SPAN_M of route progress) after which
the ground ahead on the route counts as impassable: at the next one it is marked and the route
replanned round it (cause "stuck")."""
STALL_SPAN_M: Final = 1.0
"""Route progress within which manoeuvres count as at one place [m]."""
STALL_AHEAD_M: Final = 0.5
"""Distance along the route, from the rover's nearest point, of the stall's mark [m]."""
TERRAIN_MARGIN_M: Final = 0.1
"""A hit whose map ground lies within this of the ray's height is the terrain, not an obstacle [m]."""
PLAN_WAIT_S: Final = 10.0
"""How long a waiting planner (``econav run --plan-wait``) may take for one route [s]: longer
than planning a MAX_CELLS map (~4 s). Past it the planner counts as hung: the navigator refuses
every goal from then on, naming it, and the rover stays stopped."""
SNAP_M: Final = 1.0
"""Farthest a start on undrivable ground moves to the nearest drivable grid point [m]."""
GOAL_SNAP_M: Final = 0.4
"""Farthest a goal that an obstacle found on the way (a mark) covers moves to the nearest grid
point the rover may stand on [m]: less than the goal radius (``LoopConfig.goal_radius``, 0.5 m),
so a rover at the route's end has reached the goal."""
SENSOR_HEIGHT_M: Final = 0.2
"""Height of the range sensors above the ground under the rover [m] (the chassis front face)."""


class NavState(enum.Enum):
    NO_GOAL = "no goal"
    PLANNING = "planning"
    FOLLOWING = "following"
    REFUSED = "refused"


@dataclass(frozen=True)
class PlanRequest:
    request: int
    start: tuple[float, float]
    start_yaw: float
    goal: tuple[float, float]
    marks: tuple[tuple[float, float], ...]
    """Obstacle centres seen on the way and stalls' marks, marked on the map (radius
    MARK_RADIUS_M) before planning."""


@dataclass(frozen=True)
class PlanAnswer:
    request: int
    points: NDArray[np.float64] | None
    """(N, 2) route points [m], None when refused."""
    energy_j: float
    reason: str
    """Why no route ("" when there is one)."""


class Planner(Protocol):
    """What the navigator needs of a planner: a request out, answers polled (never blocking)."""

    def submit(self, req: PlanRequest) -> None: ...

    def poll(self) -> PlanAnswer | None: ...

    def close(self) -> None: ...


def stall_mark(route: RouteProgress) -> tuple[float, float]:
    """Where the ground that keeps a rover stuck on ``route`` is marked: its point STALL_AHEAD_M
    beyond the nearest one [m]."""
    p = route.ahead(STALL_AHEAD_M)
    return (float(p[0]), float(p[1]))


def stall_due(
    recovery: Recovery, route: RouteProgress, dropped: Sequence[tuple[float, float]]
) -> tuple[float, float] | None:
    """The stall's mark to make now (module docstring), or None: the rover has not stalled
    often enough at one place, or the mark would lie within STALL_SPAN_M of one ``dropped``
    for cutting the goal off (the manoeuvres alone work on there)."""
    if recovery.started_near(STALL_SPAN_M) <= STALL_ATTEMPTS:
        return None
    mark = stall_mark(route)
    if any(math.dist(mark, d) < STALL_SPAN_M for d in dropped):
        return None
    return mark


def _disc(m: SurveyMap, centre: tuple[float, float], r: float) -> tuple[slice, slice, NDArray[np.bool_]]:
    """The rows and columns of the grid round ``centre`` [m] and, over them, the points within
    ``r`` [m] of it."""
    ny, nx = m.heights.shape
    i0 = max(0, math.floor((centre[0] - r - m.x_min) / m.resolution))
    i1 = min(nx, math.ceil((centre[0] + r - m.x_min) / m.resolution) + 1)
    j0 = max(0, math.floor((centre[1] - r - m.y_min) / m.resolution))
    j1 = min(ny, math.ceil((centre[1] + r - m.y_min) / m.resolution) + 1)
    gx, gy = np.meshgrid(
        m.x_min + np.arange(i0, i1) * m.resolution, m.y_min + np.arange(j0, j1) * m.resolution
    )
    inside: NDArray[np.bool_] = (gx - centre[0]) ** 2 + (gy - centre[1]) ** 2 <= r * r
    return slice(j0, j1), slice(i0, i1), inside


def _marked(survey: SurveyMap, marks: Sequence[tuple[float, float]]) -> SurveyMap:
    """``survey`` with a disc of radius MARK_RADIUS_M marked as obstacle at each of ``marks``."""
    if not marks:
        return survey
    ob = survey.obstacles.copy()
    for mark in marks:
        rows, cols, inside = _disc(survey, mark, MARK_RADIUS_M)
        ob[rows, cols] |= inside
    return replace(survey, obstacles=ob)


@dataclass
class _Solver:
    """The planning itself, shared by both planners: the lattice is rebuilt when the marks change.
    A start on ground the rover may not stand on (it stands beside an obstacle just marked, or
    the estimate strayed onto a grown rim) moves to the nearest drivable grid point within
    SNAP_M; the route starts there. A goal that only the marks cover (the map lets the rover
    stand there) moves to the nearest drivable grid point within GOAL_SNAP_M, where the route
    ends; farther, the goal is refused, naming the mark."""

    survey: SurveyMap
    model: BatteryModel
    radius_m: float
    max_grade: float
    _marks: tuple[tuple[float, float], ...] = ()
    _planner: BatteryPlanner | None = None
    _nearest: NDArray[np.intp] | None = None
    _snap: NDArray[np.float64] | None = None
    _unmarked: NDArray[np.bool_] | None = None
    """Where the rover may stand on the map without the marks (made at the first mark)."""

    def answer(self, req: PlanRequest) -> PlanAnswer:
        if self._planner is None or req.marks != self._marks:
            terrain = _marked(self.survey, req.marks).planner_map(self.radius_m, self.max_grade)
            self._planner, self._marks = BatteryPlanner(terrain, self.model), req.marks
            self._snap, self._nearest = ndimage.distance_transform_edt(~terrain.drivable, return_indices=True)
        t = self._planner.map
        start = req.start
        cell = t.cell(*start)
        if cell is not None and not t.drivable[cell]:
            assert self._snap is not None and self._nearest is not None
            if self._snap[cell] * t.resolution <= SNAP_M:
                j, i = (int(v) for v in self._nearest[:, cell[0], cell[1]])
                start = (t.x_min + i * t.resolution, t.y_min + j * t.resolution)
        goal = req.goal
        cell = t.cell(*goal)
        if cell is not None and not t.drivable[cell] and req.marks:
            goal_or_reason = self._goal_off_marks(req, cell)
            if isinstance(goal_or_reason, str):
                return PlanAnswer(req.request, None, math.nan, goal_or_reason)
            goal = goal_or_reason
        try:
            route = self._planner.plan(start, goal, req.start_yaw)
        except NoRouteError as e:
            return PlanAnswer(req.request, None, math.nan, str(e))
        points = route.points[:, :2]
        if start != req.start:  # the route begins where the rover is, then joins the planned one
            points = np.vstack([req.start, points])
        if float(np.hypot(*np.ptp(points, axis=0))) == 0.0:
            return PlanAnswer(req.request, None, math.nan, "the rover stands on the goal")
        return PlanAnswer(req.request, points.copy(), route.energy_j, "")

    def _goal_off_marks(self, req: PlanRequest, cell: tuple[int, int]) -> tuple[float, float] | str:
        """Where the route to ``req.goal`` (on grid point ``cell``, undrivable with the marks)
        ends: the nearest drivable grid point within GOAL_SNAP_M where the map alone lets the
        rover stand on the goal; else the reason it is refused."""
        assert self._planner is not None
        t = self._planner.map
        if self._unmarked is None:
            self._unmarked = self.survey.planner_map(self.radius_m, self.max_grade).drivable
        if not self._unmarked[cell]:
            return f"the goal {req.goal} is not drivable (an obstacle, too steep or too near the map's edge)"
        rows, cols, inside = _disc(self.survey, req.goal, GOAL_SNAP_M)
        jj, ii = np.nonzero(inside & t.drivable[rows, cols])
        if len(jj):  # the drivable grid point nearest the goal itself, not its grid point
            xs = t.x_min + (ii + cols.start) * t.resolution
            ys = t.y_min + (jj + rows.start) * t.resolution
            k = int(np.argmin(np.hypot(xs - req.goal[0], ys - req.goal[1])))
            return (float(xs[k]), float(ys[k]))
        mark = min(req.marks, key=lambda m: math.dist(m, req.goal))
        return (
            f"an obstacle the map lacks, seen at ({mark[0]:.2f}, {mark[1]:.2f}), covers the goal {req.goal}:"
            f" the nearest ground the rover may stand on is more than {GOAL_SNAP_M} m from it"
        )


class InlinePlanner:
    """Plans inside :meth:`submit` (tests, tools): deterministic, and it blocks the caller."""

    def __init__(self, survey: SurveyMap, model: BatteryModel, radius_m: float, max_grade: float) -> None:
        self._solver = _Solver(survey, model, radius_m, max_grade)
        self._answers: list[PlanAnswer] = []

    def submit(self, req: PlanRequest) -> None:
        self._answers.append(self._solver.answer(req))

    def poll(self) -> PlanAnswer | None:
        return self._answers.pop(0) if self._answers else None

    def close(self) -> None:
        self._answers.clear()


def _serve(conn: Connection, args: tuple[Any, ...]) -> None:
    """The planner process: answer requests until the pipe closes."""
    solver = _Solver(*args)
    try:
        while True:
            try:
                req = conn.recv()
            except EOFError:
                return
            try:
                answer = solver.answer(req)
            except Exception as e:  # a fault in one request refuses that goal, not every later one
                answer = PlanAnswer(req.request, None, math.nan, f"the planner failed: {e!r}")
            conn.send(answer)
    except (BrokenPipeError, KeyboardInterrupt):
        return


class PlannerProcess:
    """Plans in a child process (spawned: it shares no state or threads with the loop).

    With ``wait_s`` > 0, :meth:`poll` waits up to that long [s] for the answer to the oldest
    request still out, so each route arrives at the first decision after its request, however
    long the planning takes: a lockstep simulation then repeats, decision for decision (the
    cycle blocks meanwhile; the rover is stopped, waiting for the route). 0 (on the robot): an
    answer is taken at the first decision after it is ready."""

    def __init__(
        self, survey: SurveyMap, model: BatteryModel, radius_m: float, max_grade: float, wait_s: float = 0.0
    ) -> None:
        if not (math.isfinite(wait_s) and wait_s >= 0):
            raise ValueError(f"wait_s must be finite and >= 0, got {wait_s}")
        self.wait_s = wait_s
        self._pending = 0
        """Requests submitted and not yet answered."""
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_serve,
            args=(child, (survey, model, radius_m, max_grade)),
            name="econav-planner",
            daemon=True,
        )
        self._proc.start()
        child.close()

    @property
    def pid(self) -> int:
        """The planner process's id (to pin it to a core)."""
        assert self._proc.pid is not None
        return self._proc.pid

    def submit(self, req: PlanRequest) -> None:
        """Send ``req`` (PlannerError: the process is gone)."""
        try:
            self._conn.send(req)
        except OSError:  # BrokenPipeError: nobody reads the pipe any more
            raise self._died() from None
        self._pending += 1

    def poll(self) -> PlanAnswer | None:
        """The next answer, or None.

        Raises:
            PlannerError: the process died, or (waiting) gave no answer within ``wait_s``.
        """
        wait = self.wait_s if self._pending else 0.0
        try:
            ready = self._conn.poll(wait)
            answer: PlanAnswer | None = self._conn.recv() if ready else None
        except (EOFError, OSError):  # the pipe closed or reset: the process is gone, or going
            raise self._died() from None
        if answer is None:
            if not self._proc.is_alive():
                raise self._died()
            if wait > 0:
                raise PlannerError(f"the planner process gave no route within {wait:g} s")
            return None
        self._pending = max(0, self._pending - 1)
        return answer

    def _died(self) -> PlannerError:
        """The error for a planner process that is gone (waited for up to 1 s to be reaped)."""
        self._proc.join(timeout=1.0)
        return PlannerError(f"the planner process died (exit code {self._proc.exitcode})")

    def close(self) -> None:
        self._conn.close()
        self._proc.join(timeout=2.0)
        for stop in (self._proc.terminate, self._proc.kill):  # a stopped (SIGSTOP) child ignores TERM
            if not self._proc.is_alive():
                break
            stop()
            self._proc.join(timeout=2.0)


@dataclass
class Navigator:
    """The goal, the route and when to replan (see the module docstring)."""

    survey: SurveyMap
    planner: Planner
    radius_m: float
    """The rover's footprint radius plus the planning clearance [m]."""
    max_grade: float
    state: NavState = NavState.NO_GOAL
    goal: tuple[float, float] | None = None
    """The goal being driven to [m] (None: none yet, or the last one was refused)."""
    requested: tuple[float, float] | None = None
    """The last goal asked for [m], accepted or not."""
    route: RouteProgress | None = None
    route_energy_j: float = math.nan
    """The planner's prediction for the current route [J]."""
    refusal: str = ""
    """Why the last goal was refused ("" when it was not)."""
    failure: str = ""
    """Why the planner is out of service ("" while it is not): every goal is refused with it."""
    marks: list[tuple[float, float]] = field(default_factory=list)
    """Obstacles the rover saw that the map lacked, and ground it stalled on [m]."""
    plans: int = 0
    """Routes received (the first and every replan)."""
    replans: dict[str, int] = field(default_factory=dict)
    """Replans by cause ("strayed", "obstacle", "stuck")."""
    _request: int = 0
    _want_plan: bool = False
    _seen: int = 0
    _stall: tuple[float, float] | None = None
    """The stall's mark of the replan under way (None: none, or another cause)."""
    _stalls: list[tuple[float, float]] = field(default_factory=list)
    """This goal's stall marks (also in :attr:`marks`)."""
    _dropped: list[tuple[float, float]] = field(default_factory=list)
    """This goal's stall marks dropped for cutting it off."""
    recovery: Recovery = field(default_factory=Recovery)
    """Drives a stuck rover free (:meth:`recover`); reset with every new route."""
    _map_drivable: NDArray[np.bool_] = field(init=False, repr=False)
    """Where the rover may stand on the map alone: a new goal is judged on it (one the marks
    cover is the planner's to place or refuse, :class:`_Solver`)."""
    _drivable: NDArray[np.bool_] = field(init=False, repr=False)
    """Where the rover may stand on the map (the marks included): made here, before the loop
    runs, and updated cell by cell at a mark (the distance transform takes ~20 ms on a 20 m map,
    a cycle's budget)."""
    room: Room = field(init=False, repr=False)
    """Where a recovery manoeuvre may drive: the map's obstacles and the obstacles marked (made
    here)."""
    guard: Guard = field(init=False, repr=False)
    """Keeps the policy's actions off the obstacles of :attr:`room` (:meth:`guarded`)."""

    def __post_init__(self) -> None:
        self._map_drivable = self.survey.planner_map(self.radius_m, self.max_grade).drivable
        self._drivable = self._map_drivable.copy()
        self.room = Room(self.survey)
        self.guard = Guard(self.room)

    @property
    def waiting(self) -> str | None:
        """Why the rover may not follow a route now (None: it may)."""
        if self.state is NavState.FOLLOWING:
            return None
        if self.state is NavState.REFUSED:
            return f"goal refused: {self.refusal}"
        if self.state is NavState.PLANNING:
            return "planning the route"
        return "no goal"

    def set_goal(self, goal: tuple[float, float]) -> str | None:
        """Take ``goal`` [m]: None, and a plan from the next pose; or the reason it is refused."""
        x, y = goal
        self.requested = (float(x), float(y))
        reason = None
        if self.failure:
            reason = self.failure
        elif not (math.isfinite(x) and math.isfinite(y)):
            reason = f"the goal {goal} is not finite"
        elif not self.survey.contains(x, y):
            x0, x1, y0, y1 = self.survey.bounds
            reason = f"the goal ({x}, {y}) lies outside the map (x {x0:g}..{x1:g} m, y {y0:g}..{y1:g} m)"
        else:
            i = round((x - self.survey.x_min) / self.survey.resolution)
            j = round((y - self.survey.y_min) / self.survey.resolution)
            if not self._map_drivable[j, i]:
                reason = (
                    f"the goal ({x}, {y}) is not drivable on the map"
                    " (an obstacle, too steep or too near the map's edge)"
                )
        if reason is not None:
            self._refuse(reason)
            return reason
        self._forget_goal()
        self.goal, self.route, self.refusal = (float(x), float(y)), None, ""
        self.state, self._want_plan = NavState.PLANNING, True
        return None

    def update(self, x: float, y: float, heading: float, ranges: tuple[float, float] | None = None) -> None:
        """Once a decision, with the estimated pose (x, y [m], heading [rad]) and the range
        readings [m]: take the planner's answers, follow the route, and replan when needed. A
        pose that is not finite changes nothing (the estimator never gives one)."""
        if self.failure or not all(math.isfinite(v) for v in (x, y, heading)):
            return  # no planner to ask (the goal refused), or no pose
        try:
            self._take_answers()
        except PlannerError as e:  # no planner any more: no goal, now or later
            self.failure = str(e)
            self._refuse(self.failure)
            return
        if self.state is NavState.FOLLOWING and self.route is not None:
            self.route.update(x, y)
            if self.route.offset_m > STRAY_M:
                self._replan("strayed")
            elif (stall := stall_due(self.recovery, self.route, self._dropped)) is not None:
                if not self._mark(stall, obstacle=False):
                    return
                self._stall = stall
                self._stalls.append(stall)
                self._replan("stuck")
            elif ranges is not None and (hit := self._unmapped_hit(x, y, heading, ranges)) is not None:
                if not self._mark(hit, obstacle=True):
                    return
                self._replan("obstacle")
        if self._want_plan and self.goal is not None:
            self._request += 1
            try:
                self.planner.submit(PlanRequest(self._request, (x, y), heading, self.goal, tuple(self.marks)))
            except PlannerError as e:
                self.failure = str(e)
                self._refuse(self.failure)
            self._want_plan = False

    def _take_answers(self) -> None:
        """The planner's answers since the last decision (PlannerError: it failed)."""
        while (answer := self.planner.poll()) is not None:
            if answer.request != self._request:
                continue  # an answer to a request since superseded
            if answer.points is None and self._stall is not None:
                # the stall's mark cut the goal off: plan again without it, and drive on
                self.marks.remove(self._stall)
                self._stalls.remove(self._stall)
                self._dropped.append(self._stall)
                self._stall, self._want_plan = None, True
            elif answer.points is None:
                self._refuse(answer.reason)
            else:
                self._stall = None
                self.route, self.route_energy_j = RouteProgress(answer.points), answer.energy_j
                self.state = NavState.FOLLOWING
                self.plans += 1
                self.recovery.reset()

    def drive(
        self,
        action: int,
        x: float,
        y: float,
        heading: float,
        last_action: int | None,
        ranges: tuple[float, float] | None,
    ) -> int:
        """Once a decision while following, after :meth:`update`: the action to drive for the
        policy's ``action``: the recovery's where the rover is stuck (:meth:`recover`), else
        the guard's (:meth:`guarded`)."""
        override = self.recover(x, y, heading, last_action, ranges)
        return self.guarded(action, x, y, heading) if override is None else override

    def guarded(self, action: int, x: float, y: float, heading: float) -> int:
        """The collision guard's action for the policy's ``action`` at the pose, while following
        (:mod:`econav.controller.guard`), to be driven: its replacements are counted."""
        if self.state is not NavState.FOLLOWING or self.route is None:
            return action
        return self.guard.check(action, self.route, x, y, heading)

    def recover(
        self,
        x: float,
        y: float,
        heading: float,
        last_action: int | None,
        ranges: tuple[float, float] | None,
    ) -> int | None:
        """Once a decision while following, after :meth:`update`: the recovery's action in place
        of the policy's where the rover is stuck (:mod:`econav.controller.recovery`), or None.
        ``last_action`` is what the rover drove since the last decision (None: it was not
        driving: stopped, or the motor driver not enabled)."""
        finite = all(math.isfinite(v) for v in (x, y, heading))
        if self.state is not NavState.FOLLOWING or self.route is None or ranges is None or not finite:
            self.recovery.reset()
            return None
        return recover_on_route(self.recovery, self.room, self.route, x, y, heading, last_action, ranges)

    def features(self, x: float, y: float, heading: float) -> NDArray[np.float32]:
        """The goal and route entries of the goal-conditioned state (:func:`.route.goal_features`)."""
        assert self.goal is not None and self.route is not None, "features need a route"
        return goal_features(x, y, heading, self.goal, self.route)

    def _refuse(self, reason: str) -> None:
        """No goal any more: the rover stays stopped, saying why."""
        self._forget_goal()
        self.state, self.refusal, self.route, self.goal = NavState.REFUSED, reason, None, None
        self._want_plan = False

    def _forget_goal(self) -> None:
        """The goal's answers still to come are stale, and its stall marks gone (bad ground on
        its route, not obstacles)."""
        self._request += 1
        for stall in self._stalls:
            self.marks.remove(stall)
        self._stalls.clear()
        self._dropped.clear()
        self._stall = None

    def _replan(self, why: str) -> None:
        self.replans[why] = self.replans.get(why, 0) + 1
        self.state, self._want_plan, self._seen = NavState.PLANNING, True, 0

    def _unmapped_hit(
        self, x: float, y: float, heading: float, ranges: tuple[float, float]
    ) -> tuple[float, float] | None:
        """The nearest range hit that blocks the route and the map lacks, once seen SEEN_DECISIONS
        decisions running (module docstring); None otherwise."""
        assert self.route is not None
        if min(ranges) >= SEEN_M:  # nothing close: the usual decision costs no more than this
            self._seen = 0
            return None
        c, s = math.cos(heading), math.sin(heading)
        ahead = self.route.points[
            self.route.index : self.route.index + round(ROUTE_AHEAD_M / self.route.spacing_m)
        ]
        ground = float(self._height(x, y))
        best: tuple[float, tuple[float, float]] | None = None
        for (sx, sy, _, syaw), r in zip(RANGE_SENSORS.poses, ranges, strict=True):
            if r >= SEEN_M:
                continue
            ox, oy = x + c * sx - s * sy, y + s * sx + c * sy
            hx, hy = ox + r * math.cos(heading + syaw), oy + r * math.sin(heading + syaw)
            if not self.survey.contains(hx, hy):
                continue
            i = round((hx - self.survey.x_min) / self.survey.resolution)
            j = round((hy - self.survey.y_min) / self.survey.resolution)
            if not self._drivable[j, i]:
                continue  # the map knows it
            if float(np.min(np.hypot(ahead[:, 0] - hx, ahead[:, 1] - hy))) > self.radius_m:
                continue  # beside the route
            # the ray leaves the sensor level with the ground under the rover (slope along the heading)
            along = float(self._height(x + c * 0.5, y + s * 0.5)) - ground
            ray_z = ground + SENSOR_HEIGHT_M + (sx + r) * along / 0.5
            if float(self._height(hx, hy)) > ray_z - TERRAIN_MARGIN_M:
                continue  # the terrain rising into the ray
            if best is None or r < best[0]:
                best = (r, (hx, hy))
        self._seen = self._seen + 1 if best is not None else 0
        if best is None or self._seen < SEEN_DECISIONS:
            return None
        return best[1]

    def _mark(self, mark: tuple[float, float], obstacle: bool) -> bool:
        """Mark ``mark`` [m] for the planner (and, for an ``obstacle``, for the guard, the
        manoeuvres and the unmapped-hit test): False, and the goal refused, if it would be one
        mark too many."""
        if len(self.marks) >= MAX_MARKS:
            self._refuse(f"more than {MAX_MARKS} obstacles the map lacks or stalls; check the map")
            return False
        self.marks.append(mark)
        if obstacle:
            self._mark_drivable(mark)
        return True

    def _mark_drivable(self, mark: tuple[float, float]) -> None:
        """No standing within an obstacle's mark, grown as the planner grows obstacles; no
        manoeuvre into it."""
        self.room.marks.append((mark[0], mark[1], MARK_RADIUS_M))
        r = MARK_RADIUS_M + self.radius_m + self.survey.resolution / 2
        rows, cols, inside = _disc(self.survey, mark, r)
        self._drivable[rows, cols] &= ~inside

    def _height(self, x: float, y: float) -> float:
        s = self.survey
        return float(bilinear(s.heights, s.x_min, s.y_min, s.resolution, x, y))

    def close(self) -> None:
        self.planner.close()
