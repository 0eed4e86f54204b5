"""Software-in-the-loop runs: the loopback CAN hub, the simulated rover and the onboard
controller as three processes, with a telemetry recorder and optional faults.

:func:`run_scenario` starts, in order: the Zenoh recorder (listening, so the controller's first
cycle is recorded), ``econav bus`` (with its traffic log and hub faults), ``econav run`` (the
controller, which connects to the bus and waits for SYNC), then ``econav sim`` (which starts
the clock once it is on the bus). It waits for the controller to stop (goal, collision, or its
time limit), stops the sim and the hub, and writes the run folder:

| file              | what                                                               |
|-------------------|--------------------------------------------------------------------|
| can.log           | every CAN frame the hub forwarded (python-can .log, `cantools decode`) |
| telemetry.mcap    | the controller's Zenoh telemetry, one JSON channel per key (Foxglove) |
| truth.csv         | the plant's true pose every cycle (`econav sim --truth`)            |
| controller.json   | the controller's own summary (`econav run --summary`)               |
| sim.json          | the sim's and the motor driver's counters (`econav sim --summary`)  |
| path.png          | terrain, obstacles, the oracle's route, the driven route coloured by energy |
| summary.json      | the outcome, energies, path, oracle, loop figures, rejected frames  |
| *.out             | each process's own output                                          |

Every process it starts is stopped before it returns, also on Ctrl-C, and what was recorded
up to then is kept and summarised.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from econav.commands.sim import TRUTH_COLUMNS
from econav.errors import ScenarioError
from econav.policies import policy_path
from econav.protocol.bus import CHANNEL, HUB_HOST, HUB_INTERFACE, hub_client
from econav.protocol.timing import CONTROL_DT
from econav.tomlfile import from_table, read_toml

if TYPE_CHECKING:
    pass


@dataclass(frozen=True)
class Faults:
    """Faults a scenario injects (all off by default)."""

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
    faults: Faults = field(default_factory=Faults)
    expect: Expect = field(default_factory=Expect)

    @property
    def policy_path(self) -> Path:
        return Path(self.policy) if self.policy else policy_path(self.world)


def load_scenario(path: str | Path) -> Scenario:
    """Read a scenario TOML: top-level Scenario fields, [faults] and [expect] tables;
    ScenarioError naming the file, the table and the setting at fault."""
    raw = read_toml(path, ScenarioError)
    parts: dict[str, Any] = {}
    for name, cls in (("faults", Faults), ("expect", Expect)):
        table = raw.pop(name, {})
        if not isinstance(table, dict):
            raise ScenarioError(f"{path}: [{name}] must be a table, got {table!r}")
        for k in ("gps_outage", "delay_bursts", "driver_outage"):
            if isinstance(table.get(k), list):
                table[k] = tuple(table[k])
        parts[name] = from_table(cls, table, f"{path} [{name}]", ScenarioError)
    raw.setdefault("name", Path(path).stem)
    return from_table(Scenario, {**raw, **parts}, str(path), ScenarioError)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_port(port: int, proc: subprocess.Popen[bytes] | None = None, timeout: float = 20.0) -> None:
    """Until something listens on 127.0.0.1:port; RuntimeError if ``proc`` exits first."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"{proc.args[3]} exited early (rc {proc.returncode})")
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return
        time.sleep(0.05)
    raise TimeoutError(f"nothing listening on 127.0.0.1:{port}")


def _wait_line(path: Path, text: str, proc: subprocess.Popen[bytes], timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors="replace"):
            return
        if proc.poll() is not None:
            raise RuntimeError(f"the controller exited early: {path.read_text(errors='replace')[-800:]}")
        time.sleep(0.05)
    raise TimeoutError(f"no {text!r} in {path}")


class Processes:
    """Child processes that are all stopped (TERM, then KILL) when the block ends."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self._files: list[Any] = []

    def start(self, name: str, args: list[str]) -> subprocess.Popen[bytes]:
        log = open(self.out / f"{name}.out", "wb")  # noqa: SIM115 - closed in stop_all
        self._files.append(log)
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        p = subprocess.Popen(
            [sys.executable, "-m", "econav", *args], stdout=log, stderr=subprocess.STDOUT, env=env
        )
        self.procs[name] = p
        return p

    def stop(self, name: str, timeout: float = 10.0) -> None:
        p = self.procs.get(name)
        if p is None or p.poll() is not None:
            return
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()

    def stop_all(self) -> None:
        for name in reversed(list(self.procs)):
            self.stop(name)
        for f in self._files:
            f.close()


class Recorder:
    """Zenoh telemetry -> MCAP (one JSON channel per key) and the latest value per topic."""

    def __init__(self, path: Path, robot: str, listen: str) -> None:
        from mcap.writer import Writer

        from econav.controller.telemetry import TOPICS, key, subscribe

        self._file = open(path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._file)
        self._writer.start(profile="", library="econav")
        schema = self._writer.register_schema(
            "econav.Telemetry", "jsonschema", b'{"type": ["object", "array", "null"]}'
        )
        self._channels = {t: self._writer.register_channel(key(robot, t), "json", schema) for t in TOPICS}
        self._lock = threading.Lock()
        self.latest: dict[str, Any] = {}
        self.samples = 0
        self.poses: dict[int, tuple[float, float, float]] = {}
        """cycle -> estimated (x, y, heading)."""
        self.raw: dict[int, tuple[float, float, float]] = {}
        """cycle -> raw (GPS x, GPS y, compass heading) the controller held."""
        self._closed = False
        self._session, self._sub = subscribe(robot, self._on, listen=listen)

    def _on(self, topic: str, payload: Any) -> None:
        now = time.time_ns()
        with self._lock:
            if self._closed or topic not in self._channels:
                return
            self.latest[topic] = payload
            if topic == "pose" and payload.get("x") is not None:
                self.poses[payload["cycle"]] = (payload["x"], payload["y"], payload["heading"])
            elif topic == "sensors" and payload.get("gps") and payload.get("heading") is not None:
                self.raw[payload["cycle"]] = (*payload["gps"], payload["heading"])
            self._writer.add_message(self._channels[topic], now, json.dumps(payload).encode(), now)
            self.samples += 1

    def close(self) -> None:
        with self._lock:
            self._closed = True
        self._session.close()
        with self._lock:
            self._writer.finish()
            self._file.close()


KILL_SETTLE_S = 1.2
"""Sim time the run goes on after the controller is killed [s]."""


def _await_sim_cycle(port: int, cycle: int, timeout_s: float, alive: Callable[[], bool]) -> int | None:
    """Return the SYNC cycle index once the sim's SYNC on the bus reaches ``cycle``; None after
    ``timeout_s`` [s] or when ``alive()`` turns false (the sim or controller ended first)."""
    from econav.protocol.codec import FrameId, decode

    bus = hub_client(port)
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline and alive():
            m = bus.recv(0.1)
            if m is not None and m.arbitration_id == FrameId.SYNC:
                k = int(decode(FrameId.SYNC, bytes(m.data))["Cycle"])
                if k >= cycle:
                    return k
    finally:
        bus.shutdown()
    return None


def _rogue(port: int, stop: threading.Event) -> dict[str, int]:
    """Forge and replay wheel commands against the driver until ``stop``."""
    import can

    from econav.protocol.codec import DriveMode, FrameId, WheelCommandEncoder, decode

    sent = {"forged": 0, "replayed": 0}
    bus = hub_client(port)
    forger = WheelCommandEncoder(key=b"\x13" * 16)  # the wrong key: every MAC is bad
    last: bytes | None = None
    try:
        while not stop.is_set():
            m = bus.recv(0.05)
            if m is None:
                continue
            if m.arbitration_id == FrameId.WHEEL_COMMAND:
                last = bytes(m.data)  # a genuine command: replay it later
            elif m.arbitration_id == FrameId.SYNC:
                k = int(decode(FrameId.SYNC, bytes(m.data))["Cycle"])
                frames = [forger.encode_command(DriveMode.ENABLE, 6.0, -6.0, k)]
                sent["forged"] += 1
                if last is not None:
                    frames.append(last)
                    sent["replayed"] += 1
                for data in frames:
                    bus.send(
                        can.Message(arbitration_id=FrameId.WHEEL_COMMAND, data=data, is_extended_id=False)
                    )
    finally:
        bus.shutdown()
    return sent


def read_truth(path: Path) -> np.ndarray:
    """truth.csv -> (N, 12) array (columns of econav sim --truth); empty if none."""
    n = len(TRUTH_COLUMNS)
    if not path.exists():
        return np.zeros((0, n))
    with path.open(newline="") as f:
        rows = [r for r in csv.reader(f)][1:]
    good = []
    for r in rows:
        try:
            good.append([float(v) for v in r] if len(r) == n else None)
        except ValueError:  # a line cut by a kill
            good.append(None)
    kept = [r for r in good if r is not None]
    return np.array(kept) if kept else np.zeros((0, n))


def _read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def run_scenario(
    scn: Scenario, out: Path, progress: Callable[[str], None] | None = print, progress_every_s: float = 1.0
) -> dict[str, Any]:
    """Run ``scn`` with its run folder ``out``; returns the summary (also out/summary.json)."""
    from econav.controller.policy import OnnxPolicy

    out.mkdir(parents=True, exist_ok=True)
    OnnxPolicy(scn.policy_path)  # refuse a bad policy before starting anything (PolicyError)
    can_port, z_port = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{z_port}"
    f = scn.faults
    procs = Processes(out)
    recorder: Recorder | None = None
    rogue_stop = threading.Event()
    rogue_result: dict[str, int] = {}
    interrupted = False
    k_kill: int | None = None  # the SYNC cycle at which the controller was killed
    try:
        if f.zenoh:
            recorder = Recorder(out / "telemetry.mcap", "rover1", endpoint)
        hub_args = ["bus", "--port", str(can_port), "--log", str(out / "can.log"), "--status-every", "0"]
        hub_args += ["--max-seconds", str(scn.max_seconds + 60)]
        for flag, value in (("--drop", f.drop), ("--delay", f.delay_ms), ("--corrupt", f.corrupt)):
            if value:
                hub_args += [flag, str(value)]
        if f.delay_bursts:
            hub_args += ["--delay-bursts", str(f.delay_bursts[0]), str(f.delay_bursts[1])]
        if f.drop or f.corrupt:
            hub_args += ["--seed", str(scn.noise_seed)]
        wait_port(can_port, procs.start("bus", hub_args))
        can_args = ["--can-interface", HUB_INTERFACE, "--can-host", HUB_HOST, "--can-port", str(can_port)]
        can_args += ["--can-channel", CHANNEL]
        ctl_args = ["run", "--policy", str(scn.policy_path), "--summary", str(out / "controller.json")]
        ctl_args += ["--max-seconds", str(scn.max_seconds), *can_args]
        ctl_args += ["--telemetry-connect", endpoint] if f.zenoh else ["--no-telemetry"]
        ctl = procs.start("controller", ctl_args)
        _wait_line(out / "controller.out", "ready:", ctl)
        sim_args = [
            "sim",
            "--world",
            scn.world,
            "--truth",
            str(out / "truth.csv"),
            "--summary",
            str(out / "sim.json"),
        ]
        if scn.world_seed is not None:
            sim_args += ["--seed", str(scn.world_seed)]
        sim_args += ["--noise-seed", str(scn.noise_seed), "--max-seconds", str(scn.max_seconds + 30)]
        sim_args += ["--status-every", "0", "--realtime" if scn.realtime else "--lockstep", *can_args]
        sim_args += ["--lockstep-timeout", str(scn.lockstep_timeout_s)]
        if f.gps_outage:
            sim_args += ["--gps-outage", str(f.gps_outage[0]), str(f.gps_outage[1])]
        if f.driver_outage:
            sim_args += ["--driver-outage", str(f.driver_outage[0]), str(f.driver_outage[1])]
        if f.compass_noise_scale != 1.0:
            sim_args += ["--compass-noise-scale", str(f.compass_noise_scale)]
        sim = procs.start("sim", sim_args)
        rogue_thread = None
        if f.rogue:
            rogue_thread = threading.Thread(
                target=lambda: rogue_result.update(_rogue(can_port, rogue_stop)), name="rogue", daemon=True
            )
            rogue_thread.start()
        next_progress = time.monotonic() + progress_every_s
        if f.kill_controller_at is not None:  # at a point of sim time, whatever the machine's load
            at = round(f.kill_controller_at / CONTROL_DT)
            k_kill = _await_sim_cycle(
                can_port, at, scn.max_seconds * 10, lambda: ctl.poll() is None and sim.poll() is None
            )
            if k_kill is not None:
                ctl.kill()
        while ctl.poll() is None and k_kill is None:
            if sim.poll() is not None:
                break
            now = time.monotonic()
            if progress and now >= next_progress and recorder is not None:
                progress(_progress_line(recorder.latest))
                next_progress += progress_every_s
            time.sleep(0.05)
        if k_kill is not None:
            # the watchdog (0.2 s) and the brakes need ~1 s of sim time. Without a controller a
            # lockstep sim freewheels a cycle per lockstep timeout, slower on a loaded machine, so
            # the cycles are counted on the bus, not the wall clock (a fixed 3 s sleep gave
            # 0.62 s of sim time under load, too little for the watchdog check)
            settle = k_kill + round(KILL_SETTLE_S / CONTROL_DT)
            _await_sim_cycle(can_port, settle, 60.0, lambda: sim.poll() is None)
        if ctl.poll() is None and k_kill is None:
            ctl.wait(timeout=scn.max_seconds + 30)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        rogue_stop.set()
        procs.stop("controller")
        procs.stop("sim")
        procs.stop("bus")
        procs.stop_all()
        if recorder is not None:
            recorder.close()
    summary = summarise(scn, out, interrupted, k_kill is not None, rogue_result, recorder)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _progress_line(latest: dict[str, Any]) -> str:
    status = latest.get("status") or {}
    energy = latest.get("energy") or {}
    loop = latest.get("loop") or {}
    d = status.get("goal_distance")
    return (
        f"t {status.get('t') or 0:6.1f} s  {status.get('status', '?'):<9} "
        f"goal in {d if d is not None else float('nan'):5.1f} m  "
        f"energy {energy.get('estimated', 0.0):6.2f} u  compute {1e3 * (loop.get('compute_s') or 0):.2f} ms  "
        f"overruns {loop.get('overruns', 0)}"
    )


def summarise(
    scn: Scenario, out: Path, interrupted: bool, controller_killed: bool, rogue: dict[str, int], recorder: Any
) -> dict[str, Any]:
    """The run's summary from what the processes recorded; checks scn.expect."""
    from econav.controller.energy import path_energy
    from econav.firmware_sim.plot import Overlay, draw_world
    from econav.firmware_sim.worldgen import make_world
    from econav.training.oracle import plan

    world = make_world(scn.world, scn.world_seed)
    truth = read_truth(out / "truth.csv")
    ctl = _read_json(out / "controller.json")
    sim = _read_json(out / "sim.json")
    oracle = plan(world).min_energy
    points = truth[:, 2:5] if len(truth) else np.zeros((0, 3))
    true_energy = path_energy(points) if len(points) > 1 else 0.0
    length = float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum()) if len(points) > 1 else 0.0
    wheels = np.abs(truth[:, 6:10]) if len(truth) else np.zeros((0, 4))
    goal_dist = math.dist(points[-1, :2], world.goal) if len(points) else float("nan")
    summary: dict[str, Any] = {
        "scenario": scn.name,
        "world": scn.world,
        "policy": str(scn.policy_path),
        "mode": "realtime" if scn.realtime else "lockstep",
        "interrupted": interrupted,
        "controller_killed": controller_killed,
        "outcome": ctl.get("status", "unknown (no controller summary)"),
        "reason": ctl.get("reason"),
        "true_goal_distance_m": goal_dist,
        "energy_true_u": true_energy,
        "energy_estimated_u": ctl.get("energy_estimated"),
        "path_length_m": length,
        "sim_time_s": float(truth[-1, 1]) if len(truth) else 0.0,
        "oracle_min_energy_u": oracle.energy,
        "energy_ratio": true_energy / oracle.energy if oracle.energy > 0 else None,
        "max_wheel_speed_rad_s": float(wheels.max()) if len(wheels) else 0.0,
        "max_ground_speed_m_s": _max_ground_speed(truth),
        "loop": ctl.get("loop"),
        "controller_rejected_frames": ctl.get("rejected_frames"),
        "controller_stops": ctl.get("stops"),
        "driver": sim.get("driver"),
        "sim": sim.get("sim"),
        "rogue_sent": rogue or None,
        "telemetry_samples": recorder.samples if recorder is not None else None,
        "files": [],
    }
    if len(points) > 1:
        cum = np.concatenate([[0.0], np.cumsum(_segment_energies(points))])
        draw_world(
            world,
            out / "path.png",
            [
                Overlay(oracle.points, "oracle min-energy", "white", "--"),
                Overlay(points, "driven", energy=cum),
            ],
            f"{scn.name}: {summary['outcome']}, {true_energy:.2f} u (oracle {oracle.energy:.2f} u)",
        )
    summary["files"] = sorted({p.name for p in out.iterdir()} | {"summary.json"})
    if recorder is not None and len(truth):
        summary["estimator"] = estimator_errors(truth, recorder.poses, recorder.raw)
    summary["checks"] = check(scn.expect, summary, truth, out)
    summary["passed"] = all(c["ok"] for c in summary["checks"])
    return summary


def estimator_errors(
    truth: np.ndarray,
    poses: dict[int, tuple[float, float, float]],
    raw: dict[int, tuple[float, float, float]],
) -> dict[str, Any]:
    """Position and heading RMSE of the EKF estimate and of the raw sensors against the truth."""
    by_cycle = {int(r[0]): r for r in truth}
    est_p, est_h, raw_p, raw_h = [], [], [], []
    for k, (x, y, h) in poses.items():
        t = by_cycle.get(k)
        if t is None or k not in raw:
            continue
        gx, gy, ch = raw[k]
        est_p.append(math.hypot(x - t[2], y - t[3]))
        raw_p.append(math.hypot(gx - t[2], gy - t[3]))
        est_h.append(math.remainder(h - t[5], 2 * math.pi))
        raw_h.append(math.remainder(ch - t[5], 2 * math.pi))

    def rmse(v: list[float]) -> float | None:
        return float(np.sqrt(np.mean(np.square(v)))) if v else None

    return {
        "cycles": len(est_p),
        "position_rmse_m": rmse(est_p),
        "raw_gps_rmse_m": rmse(raw_p),
        "heading_rmse_rad": rmse(est_h),
        "raw_compass_rmse_rad": rmse(raw_h),
    }


def _max_ground_speed(truth: np.ndarray, cycles: int = 5) -> float:
    """Largest planar speed of the true path over ``cycles``-cycle windows [m/s]."""
    if len(truth) <= cycles:
        return 0.0
    p = truth[:, 2:4]
    return float((np.linalg.norm(p[cycles:] - p[:-cycles], axis=1) / (cycles * CONTROL_DT)).max())


def _segment_energies(points: np.ndarray) -> np.ndarray:
    from econav.controller.energy import segment_energies

    return segment_energies(points).energy


def read_frames(log: Path) -> list[tuple[int, bytes]]:
    """(CAN id, payload) of every frame in a python-can .log, in order (host timestamps dropped)."""
    frames = []
    for line in log.read_text().splitlines() if log.exists() else []:
        parts = line.split()
        if len(parts) >= 3 and "#" in parts[2]:
            ident, data = parts[2].split("#", 1)
            frames.append((int(ident, 16), bytes.fromhex(data)))
    return frames


def _max_commanded(frames: list[tuple[int, bytes]]) -> float:
    """The largest |LeftSpeed| or |RightSpeed| of any wheel command among ``frames`` [rad/s]."""
    from econav.errors import DecodeError
    from econav.protocol.codec import FrameId, decode

    best = 0.0
    for fid, data in frames:
        if fid == FrameId.WHEEL_COMMAND:
            try:
                sig = decode(fid, data)
            except DecodeError:
                continue  # a corrupted frame: the driver refused it too
            best = max(best, abs(sig["LeftSpeed"]), abs(sig["RightSpeed"]))
    return best


def _watchdog_trip_cycles(frames: list[tuple[int, bytes]]) -> int | None:
    """SYNC cycles from the last wheel command on the bus to the first DRIVER_STATE with
    FaultWatchdog after it (None: not raised)."""
    from econav.protocol.codec import FrameId, decode

    last = max((i for i, (fid, _) in enumerate(frames) if fid == FrameId.WHEEL_COMMAND), default=None)
    if last is None:
        return None
    syncs = 0
    for fid, data in frames[last + 1 :]:
        if fid == FrameId.SYNC:
            syncs += 1
        elif fid == FrameId.DRIVER_STATE and decode(fid, data)["FaultWatchdog"]:
            return syncs
    return None


def check(expect: Expect, s: dict[str, Any], truth: np.ndarray, out_dir: Path) -> list[dict[str, Any]]:
    """scn.expect against the summary: a list of {name, ok, detail, timing}. ``timing`` marks the
    checks of wall-clock performance (loop overruns, SYNC-to-command latency): ``econav sil``
    enforces them like any other, the pytest suite reports them without failing on a noisy
    machine (performance targets are for benchmarks, not unit tests)."""
    frames = read_frames(out_dir / "can.log")
    out = []

    def add(name: str, ok: bool, detail: str, timing: bool = False) -> None:
        out.append({"name": name, "ok": bool(ok), "detail": detail, "timing": timing})

    if expect.outcome is not None:
        allowed = [expect.outcome] if isinstance(expect.outcome, str) else list(expect.outcome)
        add(
            "outcome",
            s["outcome"] in allowed,
            f"{s['outcome']} ({s['reason']}); expected {' or '.join(allowed)}",
        )
    if expect.max_wheel_speed is not None:
        add(
            "wheel_speed",
            s["max_wheel_speed_rad_s"] <= expect.max_wheel_speed,
            f"max wheel speed {s['max_wheel_speed_rad_s']:.2f} rad/s (limit {expect.max_wheel_speed})",
        )
    commanded = _max_commanded(frames)
    add(
        "speed_limit",
        commanded <= expect.max_commanded_speed + 0.005,
        f"largest wheel command on the bus {commanded:.2f} rad/s (limit {expect.max_commanded_speed})",
    )
    if expect.max_energy_ratio is not None and s["energy_ratio"] is not None:
        add(
            "energy",
            s["energy_ratio"] <= expect.max_energy_ratio,
            f"x{s['energy_ratio']:.2f} the oracle's minimum",
        )
    counts = ((s.get("driver") or {}).get("commands")) or {}
    for k, least in expect.min_rejected.items():
        add(
            f"rejected_{k}",
            counts.get(k, 0) >= least,
            f"driver rejected {counts.get(k, 0)} ({k}); at least {least}",
        )
    for reason in expect.stops:
        seen = (s.get("controller_stops") or {}).get(reason, 0)
        add(f"stopped: {reason}", seen > 0, f"the controller stopped {seen} time(s) for: {reason}")
    loop = s.get("loop") or {}
    if expect.max_overruns is not None:
        n = loop.get("overruns")
        add(
            "overruns",
            n is not None and n <= expect.max_overruns,
            f"{n} loop overruns (limit {expect.max_overruns})",
            timing=True,
        )
    if expect.max_command_latency_p99_ms is not None:
        p99 = (loop.get("sync_to_command") or {}).get("p99_ms")
        add("command_latency", p99 is not None and p99 <= expect.max_command_latency_p99_ms,
            f"SYNC to command p99 {p99 if p99 is None else round(p99, 3)} ms "
            f"(limit {expect.max_command_latency_p99_ms} ms)", timing=True)  # fmt: skip
    if expect.watchdog_within_s is not None:
        cycles = _watchdog_trip_cycles(frames)
        t = None if cycles is None else cycles * CONTROL_DT
        add("watchdog_trip", t is not None and t <= expect.watchdog_within_s,
            f"FaultWatchdog {'never raised' if t is None else f'{t:.2f} s'} after the last command "
            f"(limit {expect.watchdog_within_s} s)")  # fmt: skip
    if expect.stop_within_s is not None:
        ok, detail = _stopped_after_last_command(truth, expect.stop_within_s)
        add("watchdog_stop", ok, detail)
    add("recorded", "can.log" in s["files"] and "truth.csv" in s["files"], "CAN log and truth recorded")
    return out


def _stopped_after_last_command(truth: np.ndarray, within_s: float) -> tuple[bool, str]:
    """After the controller's last command (the first cycle from which the sim freewheels to the
    end), all wheels below 0.3 rad/s within ``within_s`` of sim time, and stay there."""
    if len(truth) < 2:
        return False, "no truth recorded"
    freewheel = truth[:, 11]
    grew = np.diff(freewheel) > 0  # cycle i freewheeled (no command accepted)
    if not grew[-1]:
        return False, "the sim still received commands at the end"
    i = len(grew) - 1
    while i > 0 and grew[i - 1]:
        i -= 1
    t_last = truth[i, 1]
    slow = np.abs(truth[i:, 6:10]).max(axis=1) < 0.3
    if not slow[-1]:
        return False, f"wheels still turning {truth[-1, 1] - t_last:.2f} s after the last command"
    j = len(slow) - 1
    while j > 0 and slow[j - 1]:
        j -= 1
    t_stop = truth[i + j, 1]
    return (
        t_stop - t_last <= within_s,
        f"stopped {t_stop - t_last:.2f} s after the last command (limit {within_s} s)",
    )
