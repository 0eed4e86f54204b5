"""Ctrl-C on the whole process group of a drive (demo, hub, controller and sim all get SIGINT at
once): the controller's final stop reaches the bus before the hub closes, and every process
writes what it recorded."""

import json
import os
import re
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
    printed = tmp_path / "demo.out"
    with printed.open("wb") as demo_out:
        demo = subprocess.Popen(
            [sys.executable, "-m", "econav", "demo", "--out", str(out)],
            stdout=demo_out,
            stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},  # each progress line as it is printed
            start_new_session=True,  # its own process group, as a terminal's Ctrl-C sees it
        )
    try:
        # into the drive: the demo's progress line (once a second) says the controller drove
        # for a second of sim time, however long the processes took to start on a loaded machine
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and _driven_s(_read(printed)) < MIDDRIVE_S:
            assert demo.poll() is None, _read(printed)[-2000:]
            time.sleep(0.1)
        assert _driven_s(_read(printed)) >= MIDDRIVE_S, _read(printed)[-2000:]
        os.killpg(demo.pid, sig)
        demo.wait(60)
    finally:
        if demo.poll() is None:
            os.killpg(demo.pid, signal.SIGKILL)
    summary = json.loads((out / "controller.json").read_text())
    assert summary["interrupted_by"] == sig.name
    frames = [m for m in can.LogReader(str(out / "can.log")) if m.arbitration_id == FrameId.WHEEL_COMMAND]
    commands = [decode(FrameId.WHEEL_COMMAND, bytes(m.data)) for m in frames]
    # the signal came while the rover drove
    driving = [c for c in commands if int(c["Mode"]) == DriveMode.ENABLE and abs(c["LeftSpeed"]) > 0]
    assert driving, commands
    assert int(commands[-1]["Mode"]) == DriveMode.STOP
    assert (out / "summary.json").exists() and (out / "sim.json").exists()


MIDDRIVE_S = 1.0
"""Sim time [s] the drive has been driving when the signal comes (the goal is ~24 s away)."""
PROGRESS = re.compile(r"^t\s+([0-9.]+) s\s+driving", re.MULTILINE)
"""The demo's progress line while the controller drives (econav.sil.run._progress_line)."""


def _driven_s(printed: str) -> float:
    """The latest sim time [s] at which the demo's progress said "driving" (0: none yet)."""
    times = [float(t) for t in PROGRESS.findall(printed)]
    return max(times, default=0.0)


def _read(path):
    return path.read_text(errors="replace") if path.exists() else ""
