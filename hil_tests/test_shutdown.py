"""Ctrl-C on the whole process group of a drive (demo, hub, controller and sim all get SIGINT at
once): the controller's final stop reaches the bus before the hub closes, and every process
writes what it recorded."""

import json
import os
import signal
import subprocess
import sys
import time

import can
import pytest

from econav.protocol.codec import DriveMode, FrameId, decode


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_to_the_whole_group_ends_the_drive_on_a_stop(tmp_path, sig):
    out = tmp_path / "run"
    demo = subprocess.Popen(
        [sys.executable, "-m", "econav", "demo", "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
        start_new_session=True,  # its own process group, as a terminal's Ctrl-C sees it
    )
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and "ready:" not in _read(out / "controller.out"):
            time.sleep(0.1)
        time.sleep(2.5)  # into the drive (a lockstep drive to the goal takes ~6 s here)
        os.killpg(demo.pid, sig)
        demo.wait(60)
    finally:
        if demo.poll() is None:
            os.killpg(demo.pid, signal.SIGKILL)
    summary = json.loads((out / "controller.json").read_text())
    assert summary["interrupted_by"] == sig.name
    frames = [m for m in can.LogReader(str(out / "can.log")) if m.arbitration_id == FrameId.WHEEL_COMMAND]
    commands = [decode(FrameId.WHEEL_COMMAND, bytes(m.data)) for m in frames]
    # the signal came while the rover drove (how far it got in 2.5 s follows the machine's load)
    driving = [c for c in commands if int(c["Mode"]) == DriveMode.ENABLE and abs(c["LeftSpeed"]) > 0]
    assert driving, commands
    assert int(commands[-1]["Mode"]) == DriveMode.STOP
    assert (out / "summary.json").exists() and (out / "sim.json").exists()


def _read(path):
    return path.read_text(errors="replace") if path.exists() else ""
