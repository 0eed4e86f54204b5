"""A SIL scenario file's schema: the drive (:class:`Scenario`), the faults it injects
(:class:`ScenarioFaults`, the ``[faults]`` table) and what it asserts (:class:`Expect`, the
``[expect]`` table), and :func:`load_scenario` to read one from TOML."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from econav.errors import ScenarioError
from econav.policies import policy_path
from econav.tomlfile import from_table, read_toml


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


@dataclass(frozen=True)
class Scenario:
    name: str = "demo"
    world: str = "desert"
    world_seed: int | None = None
    policy: str | None = None
    """ONNX policy file (default: policies/<world>.onnx)."""
    realtime: bool = False
    """False: lockstep (as fast as the processes go, deterministic); True: the sim paces 50 Hz."""
    max_seconds: float = 120.0
    """Wall-time limit of the drive [s]."""
    noise_seed: int = 0
    lockstep_timeout_s: float = 0.5
    """Lockstep: the sim freewheels a cycle after this long without a command [s] (generous, so a
    busy machine never changes the traffic)."""
    faults: ScenarioFaults = field(default_factory=ScenarioFaults)
    expect: Expect = field(default_factory=Expect)

    @property
    def policy_path(self) -> Path:
        return Path(self.policy) if self.policy else policy_path(self.world)


def load_scenario(path: str | Path) -> Scenario:
    """Read a scenario TOML: top-level Scenario fields, [faults] and [expect] tables;
    ScenarioError naming the file, the table and the setting at fault."""
    raw = read_toml(path, ScenarioError)
    parts: dict[str, Any] = {}
    for name, cls in (("faults", ScenarioFaults), ("expect", Expect)):
        table = raw.pop(name, {})
        if not isinstance(table, dict):
            raise ScenarioError(f"{path}: [{name}] must be a table, got {table!r}")
        for k in ("gps_outage", "delay_bursts", "driver_outage"):
            if isinstance(table.get(k), list):
                table[k] = tuple(table[k])
        parts[name] = from_table(cls, table, f"{path} [{name}]", ScenarioError)
    raw.setdefault("name", Path(path).stem)
    return from_table(Scenario, {**raw, **parts}, str(path), ScenarioError)
