"""The onboard controller's cycle: frames in, estimator, state, policy, wheel command out.

:class:`OnboardController` is pure logic with no clock and no I/O of its own: the runner
(:mod:`econav.controller.runner`) hands it each received CAN frame (:meth:`receive`) and calls
:meth:`cycle` once per 20 ms period with the cycle index k (from SYNC, or its own timer); time
is t = k * period (LoopConfig.period_s: 20 ms when SYNC drives the loop). Each cycle:

1. the pose EKF (:mod:`econav.controller.estimator`) has fused each measurement as it arrived
   (:meth:`receive`: the first of a cycle first predicts one period ahead); a cycle without
   measurements only predicts;
2. safety: a bumper contact, a driver fault, the driver's heartbeat lost, or no valid sensor
   data for ``sensor_timeout_s`` (GPS: ``gps_timeout_s``, the filter coasts until then) -> stop
   and say why; reaching the goal (estimated) -> stop for good;
3. every decision period (DECISION_DT, 5 cycles at 50 Hz) the Eq 11 state is built by
   :func:`econav.controller.state.build_observation` (the code training used) from the estimate, and
   the policy picks an action;
4. a heartbeat every 0.1 s, NMT START while the driver is pre-operational, and last a signed
   WHEEL_COMMAND answering the cycle (every cycle, so the driver's watchdog stays fed) with the
   action's side speeds from :data:`econav.controller.actions.ACTION_TABLE` (never faster);
5. the ECEM ledger (:mod:`econav.controller.altitude`): each GPS altitude fix, as it arrives, goes to a
   Kalman smoother of altitude along the distance the estimate has travelled, and the smoothed
   profile's ECEM energy (:mod:`econav.controller.energy`) is added up with a climb counter that takes
   altitude noise for no climb;
6. the battery ledger (:mod:`econav.controller.battery_ledger`): each accepted DRIVER_STATE's bus
   voltage times its current is held and integrated over the cycles, the energy drawn from the
   pack as a battery monitor counts it; a driver silent for longer than ``sensor_timeout_s`` is a
   gap in it, counted and never filled in. DRIVER_STATE carries no MAC: a forged one that wins
   its alive-counter race skews the ledger (the ledger's docstring bounds by how much).

With a goal-conditioned policy a :class:`econav.controller.navigator.Navigator` holds the goal and
the route: goals come at run time (:meth:`OnboardController.request_goal`, safe from any thread,
taken at the start of a cycle), the navigator is updated once a decision with the estimated
pose, the state is Eq 11 plus the goal and route entries (:mod:`econav.controller.route`), the
policy's action passes the navigator's collision guard and recovery before it is driven, and
while it has no route (planning, refused, no goal) the rover stays stopped and says why.

Transient stops (driver fault, driver lost, stale sensors) clear themselves: when the cause is
gone the controller resets a fault, re-enables the driver and drives on; each stop is counted
with its reason. The goal and a collision latch.
"""

from __future__ import annotations

import enum
import math
import queue
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from econav.controller.actions import ACTION_NAMES, ACTION_TABLE, N_ACTIONS
from econav.controller.altitude import AltitudeLedger, AltitudeParams
from econav.controller.angles import wrap
from econav.controller.battery_ledger import BatteryLedger
from econav.controller.estimator import EstimatorParams, PoseEstimator
from econav.controller.hold import HOLD_MARGIN, ActionHold
from econav.controller.navigator import Navigator
from econav.controller.progress import ProgressCheck, ProgressConfig
from econav.controller.state import ObservationSpec, SlopeEstimator, build_observation, proximity
from econav.errors import DecodeError
from econav.protocol.codec import (
    PROTECTED,
    DriveMode,
    DriverState,
    FrameChecker,
    FrameEncoder,
    FrameId,
    NmtCommand,
    NmtState,
    NodeId,
    WheelCommandEncoder,
    decode,
    heartbeat_id,
)
from econav.protocol.e2e import USABLE, E2EStatus
from econav.protocol.nmt import encode_nmt
from econav.protocol.sync import ACCEPTED, SyncVerifier
from econav.protocol.timing import (
    CONTROL_DT,
    DECISION_DT,
    FAULT_RESET_HZ,
    GPS_TIMEOUT_S,
    HEARTBEAT_HZ,
    NODE_LOST_S,
    SENSOR_TIMEOUT_S,
)
from econav.protocol.vehicle import MAX_GROUND_SPEED, PACK

INPUT_FRAMES = frozenset(
    {FrameId.MOTOR_STATUS, FrameId.COMPASS, FrameId.GPS_POSITION, FrameId.GPS_ALTITUDE, FrameId.RANGE,
     FrameId.DRIVER_STATE, heartbeat_id(NodeId.DRIVER)}
)  # fmt: skip
"""The frames the controller reads; any other frame is ignored."""
NEEDS_START = frozenset({NmtState.BOOT_UP, NmtState.PRE_OPERATIONAL, NmtState.STOPPED})
"""Driver NMT states the controller answers with a signed NMT START, every cycle until it is
operational: after its boot, a restart, or a stop by another node."""
CONTRADICTION_S = 0.2
"""How recent the driver's "enabled" DRIVER_STATE must be for a "not operational" heartbeat to
contradict it [s] (DRIVER_STATE comes at 10 Hz and on every change)."""


def implausible_driver_state(sig: dict[str, float]) -> str | None:
    """Why a decoded DRIVER_STATE describes no driver on this rover (None: it may): a bus voltage
    above the pack's (PACK.max_voltage), or a current above the driver's overcurrent trip while
    it reports no overcurrent fault. The DBC ranges are the signals' whole raw ranges (25.5 V,
    655.35 A), so decoding refuses neither."""
    if sig["BusVoltage"] > PACK.max_voltage:
        return "implausible_voltage"
    if sig["Current"] > PACK.current_sense_a or (
        sig["Current"] > PACK.overcurrent_a and not sig["FaultOvercurrent"]
    ):
        return "implausible_current"
    return None


MAX_FRAMES_PER_CYCLE = 4
"""Most frames of one protected id the controller takes in one cycle. Each sender sends an id at
most once a cycle; a bus stalled for 50 ms (the delay50 scenario) delivers up to 3 in one cycle
behind it. More is a second sender walking the alive counter round ("too_many_frames"), unless
the loop itself was late (:meth:`OnboardController.expect_backlog`)."""
MAX_BACKLOG_CYCLES = 25
"""Most periods of the loop's own lateness that widen the next cycle's frame budget (0.5 s at
50 Hz); a longer stall gets no more (the driver's watchdog has braked the wheels by then)."""
GOAL_QUEUE = 8
"""Goals that may wait for the next cycle; more are dropped and counted (a flood)."""
RESYNC_FRAMES = 10
"""Frames of one protected id over which counter re-syncs are counted."""
RESYNC_LIMIT = 4
"""Re-syncs among an id's last RESYNC_FRAMES frames that count as forged: at 30 % loss a re-sync
(4 frames lost in a row) comes with 0.8 % of frames, and 4 of 10 about once in a million."""
FAULT_CLEARING = frozenset({DriverState.ENABLED, DriverState.STOPPED, DriverState.DISABLED})
"""Driver states that end a fault only after the controller's FAULT_RESET (a restart goes
through boot instead)."""


SIDE_SPEEDS: tuple[tuple[float, float], ...] = tuple(
    (float((w[0] + w[2]) / 2), float((w[1] + w[3]) / 2)) for w in ACTION_TABLE
)
"""Per action, the commanded (left, right) side speed [rad/s]: the mean of the action's front and
rear wheel speeds (FL, RL and FR, RR of :data:`econav.controller.actions.ACTION_TABLE`)."""


OWN_FRAMES = frozenset({FrameId.WHEEL_COMMAND, FrameId.NMT_COMMAND, heartbeat_id(NodeId.CONTROLLER)})
"""Frames only the controller sends: one received came from another node impersonating it, and
is counted ("impersonation")."""


class Policy(Protocol):
    """What the loop needs of a policy (controller.policy.OnnxPolicy, or a test double)."""

    def act(self, state: NDArray[np.float32]) -> tuple[int, NDArray[np.float32]]: ...


class Status(enum.Enum):
    STARTING = "starting"
    """Waiting for the first GPS fix and compass reading, or for the driver."""
    DRIVING = "driving"
    STOPPED = "stopped"
    """A transient stop; ``reason`` says why."""
    GOAL = "goal"
    COLLISION = "collision"


@dataclass(frozen=True)
class LoopConfig:
    goal: tuple[float, float] | None
    """Goal [m] of a fixed-goal policy; None with a navigator (which holds the goal)."""
    goal_radius: float = 0.5
    """Estimated planar distance that counts as reached [m]."""
    period_s: float = CONTROL_DT
    """Loop period [s]: the time of one cycle index step (CONTROL_DT under SYNC; 1 / rate on the
    controller's own timer). Decisions stay every DECISION_DT whatever the rate."""
    obs_spec: ObservationSpec = field(default_factory=ObservationSpec)
    progress: ProgressConfig | None = field(default_factory=ProgressConfig)
    """A fixed goal is given up when the rover stops getting nearer to it
    (:mod:`econav.controller.progress`); None: never. Goal drives (a navigator) ignore it."""
    hold_margin: float = HOLD_MARGIN
    """Goal drives keep their last action while its Q-value is within this of the greedy one's
    (:mod:`econav.controller.hold`); 0: greedy. Fixed-goal policies are driven greedily."""
    sensor_timeout_s: float = SENSOR_TIMEOUT_S
    """Compass, encoders, range or driver state older than this -> stop [s]."""
    gps_timeout_s: float = GPS_TIMEOUT_S
    """GPS older than this -> stop [s]; until then the estimator coasts on odometry."""
    driver_lost_s: float = NODE_LOST_S
    """No driver heartbeat for this long -> stop [s]."""
    bumper_frames: int = 2
    """Cycles in a row with contact in every accepted RANGE frame, and no RANGE frame refused in
    between, that count as a collision (40 ms at 50 Hz): a contact lasts, while a forger who
    replaces the genuine frames makes the genuine ones be refused (their alive counter repeats),
    which starts the count again."""
    attack_faults: int = 2
    """Authentication faults the driver reports within ``attack_window_s`` that make the controller
    stop for good with the reason "bus under attack": one is reset (a burst of noise), a second
    means someone keeps forging commands, and resetting would only let the rover crawl."""
    attack_window_s: float = 10.0
    """Window of the authentication-fault count [s]."""
    forgery_limit: int = 3
    """Forged frames within ``forgery_window_s`` (10 s) that make the controller stop for good with the
    reason "bus under attack". Forged means what no fault of the bus produces: an intact
    E2E-protected frame (valid CRC) with a value outside its DBC range or enum, an alive counter
    repeated (a second sender of that id: it won the race against the real one), or a driver
    heartbeat that says "not operational" while the driver's own DRIVER_STATE said "enabled" a
    moment before (the driver reports a state change before its heartbeat). Loss, delay and single
    bit flips (which the CRC always catches) give none; a node that reboots gives at most one per
    frame id."""
    forgery_window_s: float = 10.0
    """Window of the forged-frame count [s]: long enough that a forger who spaces its frames out
    (one false driver fault every 0.5 s) is caught too."""


@dataclass
class Sensors:
    """The latest decoded value of each input and the cycle it arrived in (None = never)."""

    wheels: NDArray[np.float64] | None = None
    wheels_k: int | None = None
    heading: float | None = None
    heading_k: int | None = None
    gps: tuple[float, float] | None = None
    gps_k: int | None = None
    altitude: float | None = None
    ranges: tuple[float, float] | None = None
    bumper: bool = False
    """Bumper contact in the last ``bumper_frames`` accepted RANGE frames in a row."""
    bumper_run: int = 0
    """Accepted RANGE frames in a row that reported contact."""
    range_k: int | None = None
    driver_state: DriverState | None = None
    driver_faults: dict[str, int] = field(default_factory=dict)
    driver_state_k: int | None = None
    driver_nmt: NmtState | None = None
    driver_hb_k: int | None = None


@dataclass
class Counters:
    frames: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    """Frames refused, by reason (E2E status or decode error)."""
    decisions: int = 0
    stops: dict[str, int] = field(default_factory=dict)


@dataclass
class CycleOutput:
    frames: list[tuple[int, bytes]]
    """(CAN id, payload) to send, in order."""
    make_telemetry: Callable[[], dict[str, Any]]
    """Builds the cycle's telemetry; the runner calls it after the frames are on the bus."""
    _telemetry: dict[str, Any] | None = None

    @property
    def telemetry(self) -> dict[str, Any]:
        if self._telemetry is None:
            self._telemetry = self.make_telemetry()
        return self._telemetry


class OnboardController:
    """One rover's onboard logic (see the module docstring)."""

    def __init__(
        self,
        policy: Policy,
        key: bytes,
        config: LoopConfig,
        estimator: EstimatorParams | None = None,
        altitude: AltitudeParams | None = None,
        navigator: Navigator | None = None,
    ) -> None:
        if (navigator is None) == (config.goal is None):
            raise ValueError("give either a goal (LoopConfig.goal) or a navigator, not both")
        self.policy = policy
        self.config = config
        self.navigator = navigator
        self._goal_requests: queue.Queue[tuple[float, float]] = queue.Queue(maxsize=GOAL_QUEUE)
        self.goals_dropped = 0
        """Goals refused because GOAL_QUEUE were already waiting for the next cycle."""
        self.estimator = PoseEstimator(estimator or EstimatorParams())
        self.slope = SlopeEstimator()
        self.key = key
        self.commands = WheelCommandEncoder(key=key)
        self.sync = SyncVerifier(key, period_s=config.period_s)
        """Accepts SYNC only with a valid MAC and in order (:mod:`econav.protocol.sync`)."""
        self.frames_out = FrameEncoder()
        self.checker = FrameChecker()
        self.sensors = Sensors()
        self.counters = Counters()
        self.status = Status.STARTING
        self.reason = "waiting for GPS and compass"
        self.action: int | None = None
        self.q_values: NDArray[np.float32] | None = None
        self.observation: NDArray[np.float32] | None = None
        self.ledger = AltitudeLedger(altitude)
        """The ECEM ledger of the estimated path (energy, path_length)."""
        self.travelled = 0.0
        """Planar distance the estimate has travelled: |speed| integrated over the cycles [m]."""
        self._last_k: int | None = None
        self._frames_this_cycle: dict[int, tuple[int, int]] = {}
        self._backlog: tuple[int, int] = (-1, 0)
        """(cycle, periods): the loop was that many periods late before that cycle's frames."""
        self._resyncs: dict[int, deque[bool]] = {}
        """Per protected id: whether each of its last frames re-synced the alive counter."""
        self._resync_k: dict[int, int] = {}
        """Per protected id: the cycle of its last re-sync."""
        """frame id -> (cycle, protected frames of that id taken in it)."""
        self._fault_since_k: int | None = None
        """Cycle of the DRIVER_STATE that began the driver's current fault (None: no fault)."""
        self._reset_sent_k: int | None = None
        """Last cycle the controller sent FAULT_RESET."""
        self._new_gps = False
        """A GPS position fix came since the last cycle."""
        self._predicted = False
        self._auth_faults: list[int] = []
        self._forgeries: list[int] = []
        """Cycles at which a forged sensor frame arrived (within the window)."""
        """Cycles at which the driver raised an authentication fault (within the window)."""
        self.attacked = False
        """Latched: the bus is under attack; the rover stays stopped."""
        fixed_goal = config.progress is not None and navigator is None
        self.progress = ProgressCheck(config.progress) if fixed_goal else None
        self.hold = None if navigator is None else ActionHold(config.hold_margin)
        self.gave_up: str | None = None
        """Latched: why the fixed goal was given up (:mod:`econav.controller.progress`)."""
        self._route_sent = -1
        """The navigator's plan count when telemetry last carried the route."""
        if not config.period_s > 0:
            raise ValueError(f"period_s must be > 0, got {config.period_s}")
        self.battery = BatteryLedger(config.period_s, config.sensor_timeout_s)
        """The battery ledger: DRIVER_STATE's BusVoltage x Current over the cycles (energy_j)."""
        self._decision_every = max(1, round(DECISION_DT / config.period_s))
        self._decision_s = self._decision_every * config.period_s
        """The time between decisions while driving [s]."""
        self._heartbeat_every = max(1, round(1.0 / (HEARTBEAT_HZ * config.period_s)))
        self._fault_reset_every = max(1, round(1.0 / (FAULT_RESET_HZ * config.period_s)))

    @property
    def energy(self) -> float:
        """ECEM energy of the estimated path so far [u] (the ledger's)."""
        return self.ledger.energy

    @property
    def path_length(self) -> float:
        """3-D length of the estimated path so far [m] (the ledger's)."""
        return self.ledger.path_length

    @property
    def halted(self) -> bool:
        """The run is over: goal, collision, a fixed goal given up, or a latched stop under attack."""
        return self.attacked or self.gave_up is not None or self.status in (Status.GOAL, Status.COLLISION)

    # ---- input -----------------------------------------------------------------------------
    def on_sync(self, data: bytes, t: float) -> int | None:
        """A SYNC frame received at time ``t`` [s] (the runner's clock): its cycle if accepted,
        else None, counted by reason ("sync_bad_mac", "sync_jump", ...)."""
        self.counters.frames += 1
        status, cycle = self.sync.verify(data, t)
        if status not in ACCEPTED:
            self._reject(f"sync_{status.value}")
        return cycle

    def expect_backlog(self, k: int, periods: int) -> None:
        """The loop ran ``periods`` periods late (a timer overrun: the thread was starved or the
        host stole its vCPU) and cycle ``k``'s frames are read behind it: each sender's frames of
        those periods arrive together, genuine and in sequence, so the cycle may take
        MAX_FRAMES_PER_CYCLE plus that many (at most MAX_BACKLOG_CYCLES) of one id."""
        self._backlog = (k, max(0, min(int(periods), MAX_BACKLOG_CYCLES)))

    def receive(self, frame_id: int, data: bytes, k: int) -> None:
        """One received frame, in cycle k; bad frames are counted by reason, never raised."""
        self.counters.frames += 1
        if frame_id in OWN_FRAMES:
            self._reject("impersonation")
            return
        # Stateless checks first (CRC, then every value), and only then the alive counter: a frame
        # with a valid CRC but a value out of range must not move the sequence state that the
        # genuine frames are judged by.
        protected = frame_id in PROTECTED
        if protected and (broken := self.checker.integrity(frame_id, data)) is not None:
            self._reject(broken.value)  # never used, and no sign of a second sender: moves nothing
            return
        if frame_id not in INPUT_FRAMES:
            return
        try:
            sig = decode(frame_id, data)
        except DecodeError as e:
            self._reject(e.reason, frame_id)
            if protected:  # a valid CRC over a value no sender of this frame makes
                self._forged(k, frame_id)
            return
        if frame_id == FrameId.DRIVER_STATE and (why := implausible_driver_state(sig)) is not None:
            self._reject(why, frame_id)  # as a decode error: a valid CRC over an impossible value
            self._forged(k, frame_id)
            return
        if protected:
            cycle, taken = self._frames_this_cycle.get(frame_id, (k, 0))
            taken = taken + 1 if cycle == k else 1
            self._frames_this_cycle[frame_id] = (k, taken)
            if taken > MAX_FRAMES_PER_CYCLE + (self._backlog[1] if self._backlog[0] == k else 0):
                self._reject("too_many_frames", frame_id)
                self._forged(k, frame_id)
                return
        behind = protected and self.checker.behind(frame_id, data)
        status = self.checker.sequence(frame_id, data) if protected else E2EStatus.OK
        if protected and self._resync_forged(k, frame_id, status, taken):
            self._reject("resync_forged", frame_id)
            self._forged(k, frame_id)
            return
        if protected and status not in USABLE:
            self._reject(status.value, frame_id)
            # a second sender of this id: it won the counter race (a repeat), or it jumped ahead
            # and the genuine sender's next frame now steps back
            if status is E2EStatus.REPEATED or behind:
                self._forged(k, frame_id)
            return
        s = self.sensors
        if frame_id == FrameId.MOTOR_STATUS:
            s.wheels = np.array([sig["SpeedFL"], sig["SpeedFR"], sig["SpeedRL"], sig["SpeedRR"]])
            s.wheels_k = k
            self._fuse("wheels")
        elif frame_id == FrameId.COMPASS:
            s.heading, s.heading_k = wrap(float(sig["Heading"])), k
            self._fuse("heading")
        elif frame_id == FrameId.GPS_POSITION:
            if int(sig["Fix"]) == 1:
                s.gps, s.gps_k = (float(sig["PosX"]), float(sig["PosY"])), k
                self._new_gps = True
                self._fuse("gps")
        elif frame_id == FrameId.GPS_ALTITUDE:
            s.altitude = float(sig["Altitude"])
            if self.estimator.initialised:  # after this cycle's GPS position, as the sensor sends them
                self.ledger.add_fix(self.travelled, s.altitude)
        elif frame_id == FrameId.RANGE:
            s.ranges = (float(sig["RangeLeft"]), float(sig["RangeRight"]))
            if not sig["Bumper"]:
                s.bumper_run = 0
            elif s.range_k != k:  # contact counts once per cycle
                s.bumper_run += 1
            s.bumper, s.range_k = s.bumper_run >= self.config.bumper_frames, k
        elif frame_id == FrameId.DRIVER_STATE:
            if sig["FaultAuthentication"] and not s.driver_faults.get("FaultAuthentication"):
                self._auth_faults.append(k)
            state = DriverState(int(sig["State"]))  # decode checked the enum
            if s.driver_state == DriverState.FAULT and state in FAULT_CLEARING:
                unasked = self._reset_sent_k is None or (
                    self._fault_since_k is not None and self._reset_sent_k < self._fault_since_k
                )
                if unasked:
                    # a driver leaves a fault only on a reset: one of the two frames was forged.
                    # Counted once per fault, and the newer believed (refusing the genuine
                    # driver's frames would let one forged fault stop the rover until its reset)
                    self._reject("fault_cleared_unasked", frame_id)
                    self._forged(k, frame_id)
            if state == DriverState.FAULT and s.driver_state != DriverState.FAULT:
                self._fault_since_k = k
            s.driver_state = state
            s.driver_faults = {n: int(v) for n, v in sig.items() if n.startswith("Fault")}
            s.driver_state_k = k
            if self._last_k is not None:  # before the first cycle a frame's k is no cycle of its own
                self.battery.reading(k, float(sig["BusVoltage"]), float(sig["Current"]))  # range-checked
        else:
            nmt = NmtState(int(sig["NmtState"]))  # decode checked the enum
            enabled = s.driver_state == DriverState.ENABLED and not self._stale(
                s.driver_state_k, k, CONTRADICTION_S
            )
            if nmt != NmtState.OPERATIONAL and enabled:
                # the driver's own E2E-protected state said "enabled" a moment ago, and the driver
                # reports leaving it there first: this heartbeat comes from another node
                self._forged(k, heartbeat_id(NodeId.DRIVER))
                self._reject("heartbeat_contradicts_state")
                return
            s.driver_nmt, s.driver_hb_k = nmt, k

    def _resync_forged(self, k: int, frame_id: int, status: E2EStatus, taken: int) -> bool:
        """Whether a counter re-sync (WRONG_SEQUENCE: a jump past the lost frames loss explains)
        is a second sender's: one in a cycle that already had a frame of this id, a frame after
        one in the same cycle (a forger jumps the counter, then sends its value in sequence), or
        RESYNC_LIMIT of the id's last RESYNC_FRAMES frames (a forger re-syncing at every genuine
        frame). One sender sends an id once a cycle, and loss alone re-syncs only after
        max_delta frames lost in a row."""
        history = self._resyncs.get(frame_id)
        if history is None:
            history = self._resyncs[frame_id] = deque(maxlen=RESYNC_FRAMES)
        resync = status is E2EStatus.WRONG_SEQUENCE
        history.append(resync)
        same_cycle = self._resync_k.get(frame_id) == k
        if resync:
            self._resync_k[frame_id] = k
        return (resync and taken > 1) or same_cycle or (resync and sum(history) >= RESYNC_LIMIT)

    def _forged(self, k: int, frame_id: int) -> None:
        """Evidence, in cycle k, of a second sender of ``frame_id``: towards the attack latch, and
        for DRIVER_STATE a mark on the battery ledger, whose readings it may have replaced."""
        self._forgeries.append(k)
        if frame_id == FrameId.DRIVER_STATE:
            self.battery.forged += 1

    def _reject(self, reason: str, frame_id: int | None = None) -> None:
        self.counters.rejected[reason] = self.counters.rejected.get(reason, 0) + 1
        if frame_id == FrameId.RANGE:  # contact must come in RANGE frames accepted in a row, no
            self.sensors.bumper_run = 0  # frame of a second sender between (a corrupt one moves nothing)

    # ---- one cycle -------------------------------------------------------------------------
    def cycle(self, k: int, freshness: int | None) -> CycleOutput:
        """Run cycle k; returns the frames to send and the telemetry.

        ``freshness``: the accepted SYNC cycle that the signed frames (NMT, wheel command) answer,
        k itself when SYNC drives the loop; None while no SYNC has been accepted, and then
        nothing is signed (the driver would refuse it)."""
        s = self.sensors
        gap = 1 if self._last_k is None else max(k - self._last_k, 1)
        self._last_k = k
        self._take_goals()
        self._estimate(gap)
        self.battery.advance(k)
        out: list[tuple[int, bytes]] = []
        if k % self._heartbeat_every == 0:
            hb = heartbeat_id(NodeId.CONTROLLER)
            out.append((hb, self.frames_out.encode(hb, {"NmtState": int(NmtState.OPERATIONAL)})))
        mode, left, right = self._decide(k)
        if mode is DriveMode.FAULT_RESET:
            self._reset_sent_k = k
        if freshness is not None:
            if (
                s.driver_nmt in (NmtState.PRE_OPERATIONAL, NmtState.BOOT_UP, NmtState.STOPPED)
                and not self.attacked
            ):
                nmt = encode_nmt(self.key, NmtCommand.START, int(NodeId.DRIVER), freshness)
                out.append((FrameId.NMT_COMMAND, nmt))
            # the wheel command goes last: a lockstep sim moves on when it arrives, so nothing of
            # this cycle can interleave with the next one on the bus
            out.append((FrameId.WHEEL_COMMAND, self.commands.encode_command(mode, left, right, freshness)))
        return CycleOutput(out, lambda: self._telemetry(k, mode, left, right))

    @property
    def goal(self) -> tuple[float, float] | None:
        """The goal being driven to [m] (None: a navigator without one)."""
        return self.navigator.goal if self.navigator is not None else self.config.goal

    def request_goal(self, x: float, y: float) -> None:
        """Ask for a new goal [m] (any thread); the next cycle hands it to the navigator, which
        plans a route or refuses it with the reason (telemetry "navigation")."""
        if self.navigator is None:
            raise ValueError("this controller drives a fixed-goal policy: it takes no goals")
        try:
            self._goal_requests.put_nowait((float(x), float(y)))
        except queue.Full:
            self.goals_dropped += 1

    def _take_goals(self) -> None:
        nav = self.navigator
        for _ in range(GOAL_QUEUE):  # bounded: a flood of goals cannot hold the cycle
            if nav is None or self._goal_requests.empty():
                return
            goal = self._goal_requests.get_nowait()
            if self.status is Status.GOAL:  # a new goal after arriving: drive on
                self._set_status(Status.STOPPED, "new goal")
            nav.set_goal(goal)
            self.action = None

    def _fuse(self, kind: str) -> None:
        """Fuse a measurement as it arrives: a lockstep SYNC then finds the estimate ready, and
        only the decision and the command stand between SYNC and the answer."""
        s, est = self.sensors, self.estimator
        if not est.initialised:
            if s.gps is not None and s.heading is not None:
                est.reset(s.gps[0], s.gps[1], s.heading, position_sigma=0.1, heading_sigma=0.05)
                self._predicted = True
            return
        if not self._predicted:  # the first measurement of a new cycle: move the state to it
            est.predict(self.config.period_s)
            self._predicted = True
        if kind == "wheels" and s.wheels is not None:
            est.update_odometry(s.wheels)
        elif kind == "heading" and s.heading is not None:
            est.update_compass(s.heading)
        elif kind == "gps" and s.gps is not None:
            est.update_gps(*s.gps)

    def _estimate(self, gap: int) -> None:
        """End of the cycle's estimation: predict if no measurement came (``gap`` cycles since the
        last cycle), the distance travelled, and the slope on a new fix."""
        s, est = self.sensors, self.estimator
        new_gps, self._new_gps = self._new_gps, False
        if est.initialised:
            missed = gap - 1 if self._predicted else gap
            if missed > 0:
                est.predict(missed * self.config.period_s)
            speed = min(abs(float(est.x[3])), MAX_GROUND_SPEED)
            self.travelled += speed * gap * self.config.period_s
        self._predicted = False
        if new_gps and s.gps is not None and est.initialised:
            z = s.altitude if s.altitude is not None else 0.0
            self.slope.update(s.gps[0], s.gps[1], z)  # as in training: raw fixes

    def _stale(self, since: int | None, k: int, limit_s: float) -> bool:
        return since is None or (k - since) * self.config.period_s > limit_s

    def _stop_reason(self, k: int) -> str | None:
        """Why the rover must not drive now (None: it may)."""
        cfg, s = self.config, self.sensors
        if self._stale(s.driver_hb_k, k, cfg.driver_lost_s):
            return "motor driver heartbeat lost"
        if s.driver_nmt is not None and s.driver_nmt != NmtState.OPERATIONAL:
            return f"motor driver not operational (nmt {s.driver_nmt.name.lower()})"
        if s.driver_state == DriverState.FAULT:
            faults = [n.removeprefix("Fault").lower() for n, v in s.driver_faults.items() if v]
            return f"motor driver fault ({', '.join(faults) or 'unspecified'})"
        for name, since, limit in (
            ("compass", s.heading_k, cfg.sensor_timeout_s),
            ("wheel encoders", s.wheels_k, cfg.sensor_timeout_s),
            ("range sensors", s.range_k, cfg.sensor_timeout_s),
            ("driver state", s.driver_state_k, cfg.sensor_timeout_s),
            ("GPS", s.gps_k, cfg.gps_timeout_s),
        ):
            if self._stale(since, k, limit):
                return f"no valid {name} data for {limit:g} s"
        return None

    def _set_status(self, status: Status, reason: str) -> None:
        changed = status is not self.status or reason != self.reason
        if changed and status in (Status.STOPPED, Status.GOAL, Status.COLLISION):
            self.counters.stops[reason] = self.counters.stops.get(reason, 0) + 1
        self.status, self.reason = status, reason

    def _decide(self, k: int) -> tuple[DriveMode, float, float]:
        cfg, s = self.config, self.sensors
        if self.halted or self._under_attack(k):
            return DriveMode.STOP, 0.0, 0.0
        if s.bumper:
            self._set_status(Status.COLLISION, "bumper contact")
            return DriveMode.STOP, 0.0, 0.0
        goal = self.goal
        if self.estimator.initialised and goal is not None:
            x, y = float(self.estimator.x[0]), float(self.estimator.x[1])
            if math.hypot(goal[0] - x, goal[1] - y) < cfg.goal_radius:
                self._set_status(Status.GOAL, "goal reached")
                return DriveMode.STOP, 0.0, 0.0
        nav = self.navigator
        if nav is not None and self.estimator.initialised and k % self._decision_every == 0:
            est = self.estimator
            nav.update(float(est.x[0]), float(est.x[1]), float(est.x[2]), s.ranges)
        reason = self._stop_reason(k)
        if reason is not None:
            if self.status is Status.STARTING:
                self.reason = reason  # not a stop: it has not started yet
            else:
                self._set_status(Status.STOPPED, reason)
            self.action = None
            if s.driver_state == DriverState.FAULT and self._may_reset_fault(k):
                return DriveMode.FAULT_RESET, 0.0, 0.0
            return DriveMode.STOP, 0.0, 0.0
        if not self.estimator.initialised:
            return DriveMode.STOP, 0.0, 0.0
        if nav is not None and (why := nav.waiting) is not None:
            self.action = None
            if self.status is Status.STARTING:
                self.reason = why
            else:
                self._set_status(Status.STOPPED, why)
            return DriveMode.STOP, 0.0, 0.0
        if s.driver_state == DriverState.ENABLED:
            self._set_status(Status.DRIVING, "driving")
        elif self.status is Status.DRIVING:  # the driver left "enabled" on its own
            self._set_status(Status.STOPPED, f"motor driver not enabled ({_name(s.driver_state)})")
        else:  # commanding enable; not driving until the driver says it is
            self.reason = f"waiting for the motor driver to enable ({_name(s.driver_state)})"
        if self.action is None or k % self._decision_every == 0:
            if self._no_progress(goal):
                return DriveMode.STOP, 0.0, 0.0
            self._decide_action()
        assert self.action is not None
        left, right = SIDE_SPEEDS[self.action]
        return DriveMode.ENABLE, left, right

    def _under_attack(self, k: int) -> bool:
        """Latch a stop once the driver has raised ``attack_faults`` authentication faults within
        ``attack_window_s``, or ``forgery_limit`` forged sensor frames came within
        ``forgery_window_s``."""
        if self.attacked:
            return True
        cfg = self.config
        if self._auth_faults:
            window = round(cfg.attack_window_s / cfg.period_s)
            self._auth_faults = [c for c in self._auth_faults if k - c <= window]
        if self._forgeries:
            window = round(cfg.forgery_window_s / cfg.period_s)
            self._forgeries = [c for c in self._forgeries if k - c <= window]
        if len(self._auth_faults) >= cfg.attack_faults or len(self._forgeries) >= cfg.forgery_limit:
            self.attacked = True
            self.action = None
            self._set_status(Status.STOPPED, "bus under attack")
        return self.attacked

    def _no_progress(self, goal: tuple[float, float] | None) -> bool:
        """At a decision while driving: whether the fixed goal is given up now, for want of
        progress toward it (the stop is then latched, with the reason)."""
        if self.progress is None or goal is None or self.status is not Status.DRIVING:
            return False  # not driving (the motor driver not enabled yet): no time to judge
        x, y = float(self.estimator.x[0]), float(self.estimator.x[1])
        if not self.progress.update(math.hypot(goal[0] - x, goal[1] - y), self._decision_s):
            return False
        self.gave_up = self.progress.config.reason()
        self.action = None
        self._set_status(Status.STOPPED, self.gave_up)
        return True

    def _may_reset_fault(self, k: int) -> bool:
        """A watchdog fault alone (the driver missed our commands: a restart, a bus outage) is
        reset at once; any other fault at most once a second, so a persisting one stays visible."""
        active = {n for n, v in self.sensors.driver_faults.items() if v}
        return active <= {"FaultWatchdog"} or k % self._fault_reset_every == 0

    def _decide_action(self) -> None:
        s, est = self.sensors, self.estimator
        goal = self.goal
        assert s.ranges is not None and goal is not None
        x, y, heading = float(est.x[0]), float(est.x[1]), float(est.x[2])
        obs = build_observation((x, y), goal, s.ranges, heading, self.slope.slope, self.config.obs_spec)
        if self.navigator is not None:
            obs = np.concatenate([obs, self.navigator.features(x, y, heading)])
        action, q = self.policy.act(obs)
        if not 0 <= action < N_ACTIONS:
            raise ValueError(f"policy returned action {action}, outside [0, {N_ACTIONS})")
        if np.shape(q) != (N_ACTIONS,):
            raise ValueError(f"policy returned Q-values of shape {np.shape(q)}, not ({N_ACTIONS},)")
        driving = self.action if s.driver_state == DriverState.ENABLED else None
        if self.hold is not None:  # the last action kept against a near-equal one
            action = self.hold.choose(action, q, obs, driving)
        if self.navigator is not None:  # a stuck rover is driven free; none into a known obstacle
            action = self.navigator.drive(action, x, y, heading, driving, s.ranges)
        self.observation, self.action, self.q_values = obs, action, q
        self.counters.decisions += 1

    # ---- telemetry -------------------------------------------------------------------------
    def _navigation(self, k: int) -> dict[str, Any]:
        """The navigator's part of the telemetry: state, reason, progress, predicted energy, and
        the route itself (every ROUTE_EVERY cycles and when it changes)."""
        nav = self.navigator
        assert nav is not None
        r = nav.route
        fresh = nav.plans != self._route_sent
        route = None
        if r is not None and (fresh or k % ROUTE_EVERY == 0):
            step = max(1, round(ROUTE_POINT_SPACING_M / r.spacing_m))
            pts = np.vstack([r.points[::step], r.points[-1:]])
            route = [[round(float(px), 3), round(float(py), 3)] for px, py in pts]
            self._route_sent = nav.plans
        return {
            "state": nav.state.value,
            "reason": nav.waiting,
            "requested": nav.requested,
            "plans": nav.plans,
            "replans": dict(nav.replans),
            "recoveries": nav.recovery.manoeuvres,
            "guarded": nav.guard.replaced,
            "recovering": nav.recovery.active and self.action is not None,
            "marked_obstacles": [list(m) for m in nav.marks],
            "route_length_m": None if r is None else r.length_m,
            "progress_m": None if r is None else r.travelled_m,
            "remaining_m": None if r is None else r.remaining_m,
            "off_route_m": None if r is None else r.offset_m,
            "predicted_j": None if r is None else nav.route_energy_j,
            "route": route,
        }

    def _telemetry(self, k: int, mode: DriveMode, left: float, right: float) -> dict[str, Any]:
        est, s = self.estimator, self.sensors
        pose = None
        if est.initialised:
            x, y, heading, speed, yaw_rate = (float(v) for v in est.x)
            pose = {"x": x, "y": y, "heading": heading, "speed": speed, "yaw_rate": yaw_rate}
            pose["covariance"] = est.P[:3, :3].tolist()
        goal = self.goal
        return {
            "cycle": k,
            "t": k * self.config.period_s,
            "status": self.status.value,
            "reason": self.reason,
            "pose": pose,
            "goal": goal,
            "goal_distance": None
            if pose is None or goal is None
            else math.hypot(goal[0] - pose["x"], goal[1] - pose["y"]),
            "navigation": None if self.navigator is None else self._navigation(k),
            "sensors": {
                "gps": s.gps,
                "altitude": s.altitude,
                "heading": s.heading,
                "ranges": s.ranges,
                "bumper": s.bumper,
                "wheels": None if s.wheels is None else s.wheels.tolist(),
                "proximity": None if s.ranges is None else proximity(list(s.ranges)).tolist(),
            },
            "state": None if self.observation is None else self.observation.tolist(),
            "policy": {
                "action": self.action,
                "action_name": None if self.action is None else ACTION_NAMES[self.action],
                "q_values": None if self.q_values is None else [float(v) for v in self.q_values],
            },
            "command": {"mode": mode.name.lower(), "left": left, "right": right},
            "energy": {
                "estimated": self.energy,
                "path_length": self.path_length,
                "battery_j": self.battery.energy_j,
                "battery_w": self.battery.power_w,
                "battery_gaps": self.battery.gaps,
            },
            "rejected": dict(self.counters.rejected),
            "alarm": "bus under attack" if self.attacked else None,
        }


ROUTE_EVERY = 50
"""Cycles between telemetry samples that carry the whole route (1 s); a new route goes at once."""
ROUTE_POINT_SPACING_M = 0.5
"""Spacing of the route points telemetry carries [m]."""


def _name(state: DriverState | None) -> str:
    return "unknown" if state is None else state.name.lower()
