"""SocketCAN: the controller and the simulated rover on a Linux kernel's vcan0.

* Everywhere: a drive joins a bus it did not start (``econav demo`` / ``econav sil`` with
  ``--can-interface``): it starts no hub, and its own reader on the bus (python-can's logger)
  writes can.log. An ``econav bus`` started beside it plays that bus here.
* ``test_vcan_*``: SocketCAN itself, where AF_CAN and vcan0/vcan1 are up: a Linux host with the
  vcan module (``ip link add dev vcan0 type vcan && ip link set up vcan0``, and vcan1) or the
  VM of hil_tests/vcan/vm.py; skipped elsewhere, with the reason.
* ``test_socketcan_suite_in_the_vm``: on a kernel without CAN, boots that VM once and runs the
  ``test_vcan_*`` tests inside it (software emulation: ~25x slower, a drive to the goal ~4 min).
  Opt in with ECONAV_VCAN_VM=1 after ``python3 hil_tests/vcan/vm.py prepare``.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import can
import pytest

from econav.protocol.codec import FrameId, database
from econav.sil import load_scenario, read_frames, run_scenario
from econav.sil.scenario import Scenario

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
SCENARIOS = HERE / "scenarios"
VCAN0 = {"interface": "socketcan", "channel": "vcan0"}
IN_VM = os.environ.get("ECONAV_IN_VCAN_VM") == "1"
"""Set by vm.py in the guest: everything runs ~25x slower than on the host."""
ARTIFACTS = os.environ.get("ECONAV_VCAN_ARTIFACTS")
"""A folder (the host's, seen over 9p) that the guest's tests copy their run folders' records to."""


def _vm():
    spec = importlib.util.spec_from_file_location("econav_vcan_vm", HERE / "vcan" / "vm.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def vcan_missing() -> str | None:
    """Why the SocketCAN tests cannot run natively here (None: they can)."""
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no AF_CAN (not Linux)"
    try:
        probe = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as e:
        return f"this kernel has no SocketCAN ({e.strerror}); the VM runs these tests (ECONAV_VCAN_VM=1)"
    probe.close()
    for channel in ("vcan0", "vcan1"):
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
            try:
                s.bind((channel,))
            except OSError as e:
                up = f"ip link add dev {channel} type vcan && ip link set up {channel}"
                return f"no {channel} ({e.strerror}): {up}"
    if shutil.which("candump") is None:
        return "no candump (apt-get install can-utils)"
    return None


@pytest.fixture(scope="module")
def vcan():
    if (why := vcan_missing()) is not None:
        pytest.skip(why)


def slow(scn: Scenario, lockstep_timeout_s: float | None = None) -> Scenario:
    """``scn`` for a drive on vcan0: no Zenoh telemetry (these tests are about the CAN path; the
    frames are the same without it, and the recorder's work in this process, which also reads
    the bus, took a quarter of a lockstep drive's time), and in the VM the waits of a machine 25x
    slower."""
    scn = replace(scn, faults=replace(scn.faults, zenoh=False))
    if not IN_VM:
        return scn
    return replace(
        scn,
        start_timeout_s=600.0,
        max_seconds=1500.0,
        lockstep_timeout_s=lockstep_timeout_s or scn.lockstep_timeout_s,
    )


def keep(run: Path, name: str) -> None:
    """Copy a run folder's records to ARTIFACTS/name (the VM's host sees them)."""
    if ARTIFACTS is None:
        return
    dest = Path(ARTIFACTS) / name
    dest.mkdir(parents=True, exist_ok=True)
    for f in run.iterdir():
        if f.is_file() and f.suffix in (".json", ".log", ".out", ".csv"):
            shutil.copy(f, dest / f.name)


def traffic(log: Path) -> list[str]:
    """The frames of a candump -L log without timestamps, through the controller's last command."""
    frames = [f"{fid:03X}#{data.hex().upper()}" for fid, data in read_frames(log)]
    last = max(i for i, f in enumerate(frames) if f.startswith("100#"))
    return frames[: last + 1]


def timestamped(log: Path) -> list[tuple[float, int, bytes, bool]]:
    with can.LogReader(log) as reader:
        return [(m.timestamp, m.arbitration_id, bytes(m.data), m.is_error_frame) for m in reader]


@contextlib.contextmanager
def candump(log: Path, channel: str = "vcan0"):
    """candump -L on ``channel`` (``vcan0,080:7FF`` filters) for the block, its log in ``log``."""
    with log.open("wb") as out:
        proc = subprocess.Popen(["candump", "-L", channel], stdout=out, stderr=subprocess.STDOUT)
        time.sleep(3.0 if IN_VM else 0.5)  # bound to the bus before the drive starts
        try:
            yield proc
        finally:
            proc.send_signal(signal.SIGTERM)
            proc.wait(10)


# ---- everywhere: a drive on a bus it did not start ------------------------------------------


@pytest.fixture
def external_hub(tmp_path):
    """An ``econav bus`` the drive did not start: (port, its process)."""
    from econav.sil import free_port, wait_port

    port = free_port()
    args = ["bus", "--port", str(port), "--status-every", "0", "--max-seconds", "300"]
    with (tmp_path / "extbus.out").open("wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "econav", *args], stdout=out, stderr=subprocess.STDOUT)
        try:
            wait_port(port, proc)
            yield port
        finally:
            proc.terminate()
            proc.wait(20)


def test_a_demo_on_a_bus_it_did_not_start_starts_no_hub_and_logs_the_bus(tmp_path, external_hub):
    out = tmp_path / "demo"
    flags = ["--can-interface", "socketcand", "--can-port", str(external_hub), "--can-channel", "vcan0"]
    done = subprocess.run(
        [sys.executable, "-m", "econav", "demo", "--out", str(out), *flags],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert "no hub" in done.stdout
    assert not (out / "bus.out").exists()  # no hub of its own
    summary = json.loads((out / "summary.json").read_text())
    assert summary["bus"] == {"hub": False, "interface": "socketcand", "channel": "vcan0",
                              "host": "127.0.0.1", "port": external_hub, "tcp_tune": True}  # fmt: skip
    assert summary["outcome"] == "goal" and summary["passed"]
    frames = read_frames(out / "can.log")
    assert len(frames) > 1000 and sum(fid == FrameId.WHEEL_COMMAND for fid, _ in frames) > 500


def test_a_drives_can_flags_name_the_bus_for_its_processes():
    import argparse

    from econav.commands.canbus import add_can_arguments, bus_arguments, bus_config, explicit_bus_config

    p = argparse.ArgumentParser()
    add_can_arguments(p)
    assert explicit_bus_config(p.parse_args([])) is None  # no flag: the drive starts its own hub
    config = explicit_bus_config(p.parse_args(["--can-interface", "socketcan", "--can-channel", "vcan0"]))
    assert config == VCAN0 and bus_arguments(config) == [
        "--can-interface", "socketcan", "--can-channel", "vcan0"]  # fmt: skip
    hub = ["--can-interface", "socketcand", "--can-port", "30001", "--can-option", "tcp_tune=false"]
    config = explicit_bus_config(p.parse_args(hub))
    assert bus_config(p.parse_args(bus_arguments(config))) == config  # what the children open


def test_hub_faults_are_refused_on_a_bus_the_drive_did_not_start(tmp_path):
    from econav.errors import ScenarioError

    for name in ("loss10", "rogue", "fuzz"):
        with pytest.raises(ScenarioError, match="need the SIL's own hub"):
            run_scenario(load_scenario(SCENARIOS / f"{name}.toml"), tmp_path / name, progress=None, bus=VCAN0)
    sil = ["sil", str(SCENARIOS / "loss10.toml"), "--out", str(tmp_path / "cli")]
    done = subprocess.run(
        [sys.executable, "-m", "econav", *sil, "--can-interface", "socketcan", "--can-channel", "vcan0"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2 and "drop need the SIL's own hub" in done.stderr


# ---- SocketCAN: vcan0 and vcan1 up (a Linux host with vcan, or the VM) ----------------------


def test_vcan_python_can_and_can_utils_share_the_bus_with_kernel_timestamps(vcan, tmp_path):
    with can.Bus(**VCAN0) as rx, can.Bus(**VCAN0) as tx:
        before = time.time()
        subprocess.run(["cansend", "vcan0", "123#DEADBEEF"], check=True, timeout=30)
        m = rx.recv(10.0)
        assert m is not None and (m.arbitration_id, bytes(m.data)) == (0x123, bytes.fromhex("DEADBEEF"))
        assert before - 0.01 <= m.timestamp <= time.time() + 0.01  # the kernel's stamp (SO_TIMESTAMPNS)
        with candump(tmp_path / "one.log"):
            tx.send(can.Message(arbitration_id=0x321, data=b"\x01\x02", is_extended_id=False))
            time.sleep(2.0 if IN_VM else 0.2)
        ((_, fid, data, _),) = timestamped(tmp_path / "one.log")
        assert (fid, data) == (0x321, b"\x01\x02")


def test_vcan_the_controller_hears_none_of_its_own_frames(vcan):
    """python-can's socketcan default, which `econav run` keeps: local loopback on (the others on
    the host hear a frame), receive_own_messages off (the sender does not)."""
    from econav.commands.canbus import open_config

    ctl, other = open_config(dict(VCAN0)), can.Bus(**VCAN0)
    own = can.Bus(**VCAN0, receive_own_messages=True)
    try:
        ctl.send(can.Message(arbitration_id=FrameId.WHEEL_COMMAND, data=bytes(8), is_extended_id=False))
        heard = other.recv(10.0)
        assert heard is not None and heard.arbitration_id == FrameId.WHEEL_COMMAND
        assert ctl.recv(1.0) is None
        own.send(can.Message(arbitration_id=0x7FF, data=b"\x00", is_extended_id=False))
        heard_by_own = [own.recv(10.0), own.recv(10.0)]  # the controller's frame, then its own echo
        assert [m.arbitration_id for m in heard_by_own if m is not None] == [FrameId.WHEEL_COMMAND, 0x7FF]
        assert ctl.recv(10.0).arbitration_id == 0x7FF and ctl.recv(1.0) is None
    finally:
        for b in (ctl, other, own):
            b.shutdown()


def test_vcan_filters_and_error_frames(vcan):
    only_sync = [{"can_id": FrameId.SYNC, "can_mask": 0x7FF, "extended": False}]
    with (
        can.Bus(**VCAN0, can_filters=only_sync) as filtered,
        can.Bus(**VCAN0) as everything,
        can.Bus(**VCAN0, ignore_rx_error_frames=True) as no_errors,
    ):
        for fid in (FrameId.WHEEL_COMMAND, FrameId.SYNC, FrameId.COMPASS):
            subprocess.run(["cansend", "vcan0", f"{fid:03X}#00"], check=True, timeout=30)
        # an error frame (CAN_ERR_FLAG | CAN_ERR_CRTL, RX warning), as a CAN controller reports one
        subprocess.run(["cansend", "vcan0", "20000004#0004000000000000"], check=True, timeout=30)
        got = [everything.recv(10.0) for _ in range(4)]
        assert [m.arbitration_id for m in got[:3]] == [FrameId.WHEEL_COMMAND, FrameId.SYNC, FrameId.COMPASS]
        assert got[3].is_error_frame and got[3].arbitration_id == 0x004
        # id filters pass error frames: the kernel filters those by CAN_RAW_ERR_FILTER, which
        # python-can sets to every class unless ignore_rx_error_frames
        m, error = filtered.recv(5.0), filtered.recv(5.0)
        assert m is not None and m.arbitration_id == FrameId.SYNC
        assert error is not None and error.is_error_frame
        assert filtered.recv(1.0) is None
        assert [no_errors.recv(5.0).arbitration_id for _ in range(3)] == [0x100, 0x080, 0x1A1]
        assert no_errors.recv(1.0) is None


def test_vcan_a_burst_of_10000_frames_waits_whole_in_the_buffer_open_config_asks_for(vcan):
    """A reader that reads nothing while cangen sends 10,000 frames as fast as it can: the
    socket open_config gives (SOCKETCAN_RCVBUF) keeps them all; one at the kernel's default loses
    most of them."""
    from econav.commands.canbus import open_config

    n = 10_000
    bus, default = open_config(dict(VCAN0)), can.Bus(**VCAN0)
    try:
        granted = bus.socket.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        if granted < 8_000_000:
            pytest.skip(f"receive buffer capped at {granted} bytes: sysctl -w net.core.rmem_max=8388608")
        # as fast as it can (-g 0), polling where the device queue is full (-p), id 0x123, 8 bytes
        cangen = ["cangen", "vcan0", "-g", "0", "-p", "10", "-n", str(n), "-I", "123", "-L", "8", "-D", "i"]
        subprocess.run(cangen, check=True, timeout=600)
        got = sum(1 for _ in iter(lambda: bus.recv(1.0), None))
        kept = sum(1 for _ in iter(lambda: default.recv(1.0), None))
    finally:
        bus.shutdown()
        default.shutdown()
    print(f"burst of {n}: {got} kept in {granted} bytes, {kept} at the default")
    assert got == n and kept < n


HUB_CYCLES = 300
"""The hub's nominal drive, the reference for vcan0's, is cut after 6 s of sim time: in the VM a
whole drive takes ~10 minutes of CI's, and lockstep makes the first cycles' traffic the test."""


@pytest.fixture(scope="module")
def nominal_drives(vcan, tmp_path_factory):
    """The nominal lockstep drive over the hub (its first HUB_CYCLES cycles) and over vcan0 to
    the goal (candump -L and a filtered candump beside it), in one machine: {name: (run folder,
    summary)}."""
    base = tmp_path_factory.mktemp("nominal")
    scn = slow(load_scenario(SCENARIOS / "nominal.toml"), lockstep_timeout_s=5.0)
    cut = replace(scn, max_cycles=HUB_CYCLES, expect=replace(scn.expect, outcome="driving"))
    runs = {"hub": (base / "hub", run_scenario(cut, base / "hub", progress=None, draw=not IN_VM))}
    with candump(base / "candump.log"), candump(base / "sync.log", f"vcan0,{FrameId.SYNC:03X}:7FF"):
        vc = run_scenario(scn, base / "vcan0", progress=None, bus=VCAN0, draw=not IN_VM)
        runs["vcan0"] = (base / "vcan0", vc)
    for name, (out, _) in runs.items():
        keep(out, f"nominal-{name}")
    for log in ("candump.log", "sync.log"):
        if ARTIFACTS is not None:
            shutil.copy(base / log, Path(ARTIFACTS) / log)
    return base, runs


def before_last_sync(frames: list[str]) -> list[str]:
    """The frames before the last SYNC: the cycles a drive cut short ran whole."""
    return frames[: max(i for i, f in enumerate(frames) if f.startswith(f"{FrameId.SYNC:03X}#"))]


def test_vcan_the_lockstep_drive_reaches_the_goal_with_the_hubs_traffic(nominal_drives):
    _, runs = nominal_drives
    (hub_out, hub), (vcan_out, vc) = runs["hub"], runs["vcan0"]
    assert vc["outcome"] == "goal" and vc["passed"], [c for c in vc["checks"] if not c["ok"]]
    # the battery ledger is judged over a whole drive (vcan0's): 6 s in, it trails the meter ~7 %
    assert hub["outcome"] == "driving"
    assert not [c for c in hub["checks"] if not c["ok"] and c["name"] != "battery_ledger"], hub["checks"]
    assert hub["loop"]["cycles"] == HUB_CYCLES and vc["loop"]["cycles"] > 3 * HUB_CYCLES
    assert vc["bus"] == {"hub": False, **VCAN0} and hub["bus"]["hub"] is True
    a = before_last_sync(traffic(hub_out / "can.log"))
    b = traffic(vcan_out / "can.log")
    commands = sum(f.startswith(f"{FrameId.WHEEL_COMMAND:03X}#") for f in a)
    assert len(a) > 1000 and commands > HUB_CYCLES * 0.9
    assert a == b[: len(a)]  # the same frames in the same order: the same decisions


def test_vcan_candump_recorded_the_drive_and_every_frame_decodes_with_the_dbc(nominal_drives):
    base, runs = nominal_drives
    tap = timestamped(runs["vcan0"][0] / "can.log")
    dumped = timestamped(base / "candump.log")
    assert [f[1:] for f in dumped] == [f[1:] for f in tap]  # two readers, one bus: the same frames
    # both are the kernel's receive timestamps: the one skb each socket got a clone of
    assert max(abs(d[0] - t[0]) for d, t in zip(dumped, tap, strict=True)) < 2e-6
    stamps = [d[0] for d in dumped]
    assert stamps == sorted(stamps)
    db = database()
    for _, fid, data, error in dumped:
        assert not error
        db.decode_message(fid, data)  # raises on a frame the DBC does not describe
    assert len(dumped) > 6000


def test_vcan_a_filtered_reader_hears_only_its_frames(nominal_drives):
    base, runs = nominal_drives
    syncs = [f[1:] for f in timestamped(base / "sync.log")]
    expected = [f[1:] for f in timestamped(runs["vcan0"][0] / "can.log") if f[1] == FrameId.SYNC]
    assert syncs == expected and len(syncs) > 1000


def test_vcan_the_controller_was_fed_none_of_its_own_frames_in_the_drive(nominal_drives):
    _, runs = nominal_drives
    summary = runs["vcan0"][1]
    assert "impersonation" not in (summary["controller_rejected_frames"] or {})  # its own ids, heard back
    assert not summary["controller_rejected_frames"]  # as over the hub: nothing refused
    assert not runs["hub"][1]["controller_rejected_frames"]


def test_vcan_no_forgery_is_accepted_nor_keeps_a_rover_moving_whose_controller_was_killed(vcan, tmp_path):
    """A third process forges (wrong key) and replays wheel commands for every SYNC and sends
    error frames while the controller drives; the controller is killed (SIGKILL) at 3 s of sim
    time and the forger goes on: the driver's refusals count the forgeries (rogue.toml's least
    counts, and mac refusals at least 90 % of the forged commands sent), none of the forged
    payloads is among the commands the driver accepted (before the kill or after), no accepted
    command asks more than the action table's 6 rad/s, and the driver's watchdog stops the rover as it
    does on a quiet bus (kill_controller.toml's limits: a forgery it accepted after the kill
    would keep the wheels turning).
    One drive for both (in the VM a drive's start alone takes ~2.5 minutes)."""
    kill = load_scenario(SCENARIOS / "kill_controller.toml")
    rogue = load_scenario(SCENARIOS / "rogue.toml")  # its refusals; the forger is another process
    scn = replace(kill, expect=replace(kill.expect, min_rejected=rogue.expect.min_rejected))
    scn = slow(scn, lockstep_timeout_s=0.5)
    sent_file = tmp_path / "forger.json"
    with (tmp_path / "forger.out").open("wb") as out:
        forger = subprocess.Popen(
            [sys.executable, str(HERE / "vcan" / "forger.py"), "--channel", "vcan0", "--out", str(sent_file)],
            stdout=out,
            stderr=subprocess.STDOUT,
        )
        deadline = time.monotonic() + (300 if IN_VM else 30)
        while "on the bus" not in (tmp_path / "forger.out").read_text() and time.monotonic() < deadline:
            assert forger.poll() is None, (tmp_path / "forger.out").read_text()
            time.sleep(0.2)
        try:
            summary = run_scenario(scn, tmp_path / "run", progress=None, bus=VCAN0, draw=not IN_VM)
        finally:
            forger.terminate()
            forger.wait(60)
    keep(tmp_path / "run", "forger_kill-vcan0")
    sent = json.loads(sent_file.read_text())
    driver = summary["driver"]["commands"]
    assert summary["controller_killed"]
    assert not [c for c in summary["checks"] if not c["ok"]], summary["checks"]
    checked = {c["name"] for c in summary["checks"]}
    assert {"watchdog_trip", "watchdog_stop", "rejected_mac", "rejected_replay"} <= checked
    assert summary["path_length_m"] > 0.5  # it was driving when the controller died
    assert sent["forged"] >= 50 and sent["replayed"] >= 50 and sent["error_frames"] >= 5, sent
    assert driver["mac"] >= sent["forged"] * 0.9 and driver["replay"] >= 50, (driver, sent)
    accepted = set(json.loads((tmp_path / "run" / "sim.json").read_text())["driver"]["accepted_commands"])
    assert len(accepted) > 50 and len(sent["forged_payloads"]) == sent["forged"]
    assert not accepted & set(sent["forged_payloads"])
    assert summary["max_accepted_command_rad_s"] <= 6.0


# ---- without CAN in this kernel: the tests above in the VM ----------------------------------


def figures_line(run: Path) -> str:
    """One line of a guest run's figures (its summary.json and can.log)."""
    s = json.loads((run / "summary.json").read_text())
    bus = "hub" if s["bus"]["hub"] else f"{s['bus']['interface']} {s['bus'].get('channel')}"
    rejected = {k: v for k, v in ((s["driver"] or {}).get("commands") or {}).items() if v and k != "accepted"}
    watchdog = [c["detail"] for c in s["checks"] if c["name"].startswith("watchdog")]
    return (
        f"  {run.name}: {bus}, {s['outcome']} after {s['sim_time_s']:.1f} s of sim time, "
        f"{(s['loop'] or {}).get('cycles', '-')} cycles, {len(read_frames(run / 'can.log'))} frames logged; "
        f"driver refused {rejected or 'none'}; controller refused {s['controller_rejected_frames'] or 'none'}"
        + (f"; {'; '.join(watchdog)}" if watchdog else "")
    )


VM_TIMEOUT_S = 2400.0
"""The whole guest session's limit [s] (measured: see docs/socketcan.md)."""


def test_socketcan_suite_in_the_vm(tmp_path):
    if IN_VM:
        pytest.skip("inside the VM already")
    if vcan_missing() is None:
        pytest.skip("this kernel has vcan: the test_vcan_* tests ran natively")
    vm = _vm()
    if (why := vm.prepared()) is not None:
        pytest.skip(f"no SocketCAN here and no VM ({why}): python3 hil_tests/vcan/vm.py prepare")
    if os.environ.get("ECONAV_VCAN_VM") != "1":
        pytest.skip("no SocketCAN in this kernel: ECONAV_VCAN_VM=1 runs the test_vcan_* tests in the VM")
    artifacts = tmp_path / "guest"
    artifacts.mkdir()
    console = tmp_path / "console.log"
    pytest_args = ["-q", "-rs", "--color=no", "--durations=0", "-p", "no:cacheprovider"]
    command = [sys.executable, "-m", "pytest", *pytest_args, __file__, "-k", "vcan and not in_the_vm"]
    started = time.monotonic()
    rc = vm.run(command, REPO, {"ECONAV_VCAN_ARTIFACTS": str(artifacts)}, VM_TIMEOUT_S, console=console)
    took = time.monotonic() - started
    tail = console.read_text(errors="replace")[-6000:]
    print(f"the VM's pytest session: rc {rc} after {took:.0f} s\n{tail}")
    assert rc == 0, tail
    closing = [line for line in tail.splitlines() if " passed" in line][-1]
    assert "failed" not in closing and "skipped" not in closing, closing
    for run in sorted(p for p in artifacts.iterdir() if (p / "summary.json").exists()):
        print(figures_line(run))
    logs = [artifacts / f"nominal-{name}" / "can.log" for name in ("hub", "vcan0")]
    bench = [sys.executable, str(REPO / "benchmarks" / "vcan_latency.py"), "--logs", *map(str, logs)]
    print(subprocess.run(bench, capture_output=True, text=True, check=True).stdout)  # the VM's figures
