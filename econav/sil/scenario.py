"""A SIL scenario file's schema: the drive (:class:`Scenario`), the faults it injects
(:class:`ScenarioFaults`, the ``[faults]`` table) and what it asserts (:class:`Expect`, the
``[expect]`` table), and :func:`load_scenario` to read one from TOML."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from econav.errors import ScenarioError
from econav.policies import policy_path
from econav.tomlfile import check_choice, check_range, check_seed, from_table, read_toml

NO_CONTROLLER_SUMMARY = "unknown (no controller summary)"
"""The summary's outcome when the controller wrote no summary (it was killed)."""


def worlds() -> tuple[str, ...]:
    """The world kinds a scenario may name."""
    from econav.firmware_sim.worldgen import KINDS

    return KINDS


def outcomes() -> tuple[str, ...]:
    """The outcomes a run can end with: the controller's statuses, or NO_CONTROLLER_SUMMARY."""
    from econav.controller.loop import Status

    return (*(s.value for s in Status), NO_CONTROLLER_SUMMARY)


def driver_counters() -> tuple[str, ...]:
    """The motor driver's counters of rejected wheel commands (``min_rejected`` keys)."""
    from econav.protocol.codec import CommandVerdict

    return tuple(v.value for v in CommandVerdict if v is not CommandVerdict.ACCEPTED)


def controller_reasons() -> tuple[str, ...]:
    """The reasons the controller counts refused frames by (``controller_rejected`` keys)."""
    from econav.protocol.e2e import E2EStatus
    from econav.protocol.sync import SyncStatus

    decode = ("unknown_id", "length", "payload", "range", "enum", "impersonation")
    e2e = tuple(s.value for s in E2EStatus)
    sync = tuple(f"sync_{s.value}" for s in SyncStatus)
    return decode + e2e + sync


def _check_interval(value: tuple[float, float] | None, name: str) -> None:
    """A (t0, t1) pair [s] with 0 <= t0 < t1, both finite (None passes)."""
    if value is None:
        return
    t0, t1 = value
    check_range(t0, f"{name}[0]", 0)
    check_range(t1, f"{name}[1]", 0)
    if not t0 < t1:
        raise ValueError(f"{name}: must be [t0, t1] with t0 < t1, got {list(value)}")


@dataclass(frozen=True)
class ScenarioFaults:
    """Faults a scenario injects (all off by default): its ``[faults]`` table. The hub's own
    share of them is :class:`econav.firmware_sim.canhub.Faults`."""

    drop: float = 0.0
    """Probability the hub drops a frame [-]."""
    delay_ms: float = 0.0
    """Extra delay the hub adds to every frame [ms] (in bursts if delay_bursts is set)."""
    delay_bursts: tuple[float, float] | None = None
    """(every_s, length_s): the delay applies for length_s at the start of every every_s."""
    corrupt: float = 0.0
    """Probability the hub flips a bit in a frame [-]."""
    gps_outage: tuple[float, float] | None = None
    """(t0, t1) [s] without GPS frames."""
    driver_outage: tuple[float, float] | None = None
    """(t0, t1) [s of sim time]: the motor driver is dead, then restarts from boot."""
    compass_noise_scale: float = 1.0
    """Compass noise multiplier [-]."""
    rogue: bool = False
    """A rogue client sends forged and replayed wheel commands 50 times a second."""
    kill_controller_at: float | None = None
    """Sim time at which the controller process is killed (SIGKILL) [s]: when the sim's SYNC on
    the bus reaches that cycle (wall time would land anywhere on a loaded machine, even before
    the rover moved)."""
    zenoh: bool = True
    """False: no telemetry side at all (the controller runs with --no-telemetry)."""
    attack: str | None = None
    """An attacker node on the bus during the drive: one of :data:`econav.sil.attacks.ATTACKS`."""
    attack_seed: int = 0
    """Seed of the attacker's random choices."""
    attack_rate: int = 40
    """Frames the ``fuzz`` and ``fuzz_drive`` attackers send per SYNC."""
    extra_obstacles: list[list[float]] = field(default_factory=list)
    """[[x, y, r], ...] [m]: boulders in the simulated world that the map file lacks."""

    def __post_init__(self) -> None:
        if self.attack is not None:
            from econav.sil.attacks import ATTACKS

            check_choice(self.attack, "attack", ATTACKS)
        check_seed(self.attack_seed, "attack_seed")
        check_range(self.attack_rate, "attack_rate", 1, 10_000)
        for name in ("drop", "corrupt"):
            check_range(getattr(self, name), name, 0, 1)
        for name in ("delay_ms", "compass_noise_scale", "kill_controller_at"):
            check_range(getattr(self, name), name, 0)
        if self.delay_bursts is not None:
            every, length = self.delay_bursts
            check_range(every, "delay_bursts[0]", 0, lo_open=True)
            check_range(length, "delay_bursts[1]", 0, every)
        _check_interval(self.gps_outage, "gps_outage")
        _check_interval(self.driver_outage, "driver_outage")
        for i, ob in enumerate(self.extra_obstacles):
            if len(ob) != 3:
                raise ValueError(f"extra_obstacles[{i}]: must be [x, y, r] [m], got {ob!r}")
            check_range(ob[2], f"extra_obstacles[{i}] r", 0.05, 2.0)


@dataclass(frozen=True)
class Expect:
    """What a scenario asserts (None = not checked)."""

    outcome: str | list[str] | None = "goal"
    """The controller's final status, or a list of acceptable ones: "goal", "collision",
    "stopped", "driving" (still going at the time limit)."""
    max_wheel_speed: float | None = None
    """If set, no wheel may measure faster than this [rad/s]. Not checked by default: the plant's
    2 N m motors cannot hold the wheels on a steep descent (measured: 6.75 rad/s on the desert
    after a restart on a dune, 7.98 rad/s and 0.90 m/s ground speed down the rocky world's
    37 % slopes, all with 6.0 rad/s commanded), so a measured limit tests the plant, not the
    controller. The summary reports both maxima; the commands are checked."""
    max_commanded_speed: float = 6.0
    """No wheel command on the bus may ask for more than this [rad/s] (the action table's v_max)."""
    max_energy_ratio: float | None = None
    """True energy / oracle minimum at most this."""
    min_rejected: dict[str, int] = field(default_factory=dict)
    """Driver counters of rejected commands at least these (e.g. {"mac": 50})."""
    stop_within_s: float | None = None
    """After the last command on the bus, every wheel below 0.3 rad/s within this [s of sim time]."""
    stops: list[str] = field(default_factory=list)
    """Stop reasons the controller must have reported (e.g. "motor driver heartbeat lost")."""
    max_overruns: int | None = None
    """The controller's loop overruns at most this many."""
    max_command_latency_p99_ms: float | None = None
    """p99 of the controller's SYNC-received to command-sent time at most this [ms]."""
    watchdog_within_s: float | None = None
    """After the last command on the bus, the driver reports FaultWatchdog within this [s of sim time]."""
    controller_rejected: dict[str, int] = field(default_factory=dict)
    """Frames the controller refused, by reason, at least these (e.g. {"sync_bad_mac": 100})."""
    min_nmt_rejected: int | None = None
    """NMT commands the driver refused (forged, replayed or malformed) at least this many."""
    reason: str | None = None
    """Text the controller's final reason must contain (e.g. "goal refused")."""

    replans: dict[str, int] = field(default_factory=dict)
    """Goal-conditioned runs: replans by cause ("strayed", "obstacle", "stuck") at least these."""

    def __post_init__(self) -> None:
        if isinstance(self.outcome, list):
            if not self.outcome:
                raise ValueError("outcome: must name at least one outcome, got []")
            for o in self.outcome:
                check_choice(o, "outcome", outcomes())
        elif self.outcome is not None:
            check_choice(self.outcome, "outcome", outcomes())
        check_range(self.max_energy_ratio, "max_energy_ratio", 0, lo_open=True)
        for name in ("max_wheel_speed", "max_commanded_speed", "max_command_latency_p99_ms", "max_overruns",
                     "stop_within_s", "watchdog_within_s"):  # fmt: skip
            check_range(getattr(self, name), name, 0)
        for k, least in self.min_rejected.items():
            check_choice(k, "min_rejected", driver_counters())
            check_range(least, f"min_rejected.{k}", 0)
        for k, least in self.controller_rejected.items():
            check_choice(k, "controller_rejected", controller_reasons())
            check_range(least, f"controller_rejected.{k}", 0)
        check_range(self.min_nmt_rejected, "min_nmt_rejected", 0)

        for reason in self.stops:
            if not reason.strip():
                raise ValueError(f"stops: must be the stop reasons the controller reports, got {reason!r}")


@dataclass(frozen=True)
class Scenario:
    """One SIL drive: the top-level settings of a scenario file, its faults and expectations."""

    name: str = "demo"
    """Names the run folder (runs/sil-<name>-<time>); a file's name without .toml by default."""
    world: str = "desert"
    """World kind: one of :func:`worlds`."""
    world_seed: int | None = None
    policy: str | None = None
    """ONNX policy file (default: policies/goal.onnx with a goal, else policies/<world>.onnx)."""
    realtime: bool = False
    """False: lockstep (as fast as the processes go, deterministic); True: the sim paces 50 Hz."""
    max_seconds: float = 120.0
    """Wall-time limit of the drive [s]."""
    max_cycles: int | None = None
    """The controller stops after this many cycles (a drive cut short at a point of sim time:
    outcome "driving" unless it ended first); None: no limit."""
    rt_priority: int | None = None
    """The controller's loop thread SCHED_FIFO at this priority (``econav run --rt-priority``).
    Where the OS refuses it the drive runs at normal priority and the summary says why; the
    timing expectations fail ``econav sil`` when missed either way (the pytest suite reports
    them, see :func:`econav.sil.checks.check`)."""
    cpu: int | None = None
    """The CPU the controller's loop thread is pinned to (``econav run --cpu``)."""
    noise_seed: int = 0
    """Seed of the sensor noise and the hub's fault draws."""
    lockstep_timeout_s: float = 0.5
    """Lockstep: the sim freewheels a cycle after this long without a command [s] (generous, so a
    busy machine never changes the traffic)."""
    start_timeout_s: float = 30.0
    """How long each process may take to join the bus and say it is ready [s] (the controller
    imports onnxruntime, zenoh and python-can first: ~4 s here, minutes under software emulation)."""
    start: tuple[float, float] | None = None
    """Start [m] instead of the world's default (the rover faces its first goal)."""
    goal: tuple[float, float] | None = None
    """A goal-conditioned policy's first goal [m], given on the controller's command line; the
    controller plans on the world's map file (written to the run folder, without extra_obstacles)."""
    goals: list[list[float]] = field(default_factory=list)
    """[[t, x, y], ...]: later goals [m], each sent on Zenoh (econav/<robot>/goal) once the sim
    reaches t [s of sim time]."""
    patrol: bool = False
    """A goal-conditioned drive that does not end: each time the rover comes within
    PATROL_SWITCH_M of its goal the next goal is the other end (start, goal, start, ...), sent
    on Zenoh, until max_seconds (soaks)."""
    faults: ScenarioFaults = field(default_factory=ScenarioFaults)
    expect: Expect = field(default_factory=Expect)

    def __post_init__(self) -> None:
        if not self.name.strip() or "/" in self.name or "\\" in self.name:
            raise ValueError(f"name: must be a plain name (it names the run folder), got {self.name!r}")
        check_choice(self.world, "world", worlds())
        check_seed(self.world_seed, "world_seed")
        check_seed(self.noise_seed, "noise_seed")
        if self.policy is not None and not self.policy.strip():
            raise ValueError("policy: must be an ONNX policy file, got ''")
        check_range(self.max_seconds, "max_seconds", 0, lo_open=True)
        if self.max_cycles is not None:
            check_range(self.max_cycles, "max_cycles", 1)
        if self.rt_priority is not None:
            check_range(self.rt_priority, "rt_priority", 1, 99)
        if self.cpu is not None:
            check_range(self.cpu, "cpu", 0)
        check_range(self.lockstep_timeout_s, "lockstep_timeout_s", 0, lo_open=True)
        check_range(self.start_timeout_s, "start_timeout_s", 0, lo_open=True)
        for i, g in enumerate(self.goals):
            if len(g) != 3:
                raise ValueError(f"goals[{i}]: must be [t, x, y] [s, m, m], got {g!r}")
            check_range(g[0], f"goals[{i}] t", 0)
        if self.goals and not self.faults.zenoh:
            raise ValueError("goals: later goals go on Zenoh; they need faults.zenoh = true")
        if self.patrol and (self.goal is None or self.goals or not self.faults.zenoh):
            raise ValueError("patrol: needs a goal, no goals list, and faults.zenoh = true")

    @property
    def policy_path(self) -> Path:
        """The policy file: ``policy``, else the shipped goal-conditioned one for a run with a
        goal, else the world's shipped one."""
        if self.policy:
            return Path(self.policy)
        return policy_path("goal" if self.goal is not None or self.goals else self.world)


def load_scenario(path: str | Path) -> Scenario:
    """Read a scenario TOML: top-level Scenario fields, [faults] and [expect] tables;
    ScenarioError naming the file, the table and the setting at fault. A scenario names its
    world: a file without ``world`` (an empty one too) is refused, not driven on the defaults."""
    raw: dict[str, Any] = read_toml(path, ScenarioError)
    if not raw:
        raise ScenarioError(f'{path}: an empty scenario: it names no world (e.g. world = "desert")')
    if "world" not in raw:
        raise ScenarioError(f"{path} world: missing; a scenario names its world ({', '.join(worlds())})")
    raw.setdefault("name", Path(path).stem)
    return from_table(Scenario, raw, str(path), ScenarioError)
