"""Readers of a SIL run folder's recordings: the plant's truth (truth.csv, a structured array
with one field per column of ``econav sim --truth``), the hub's CAN log (can.log, through
python-can's :func:`can.LogReader`) and the processes' JSON summaries. Each reads what a killed
process left: no file is an empty record, a line cut by the kill is dropped."""

from __future__ import annotations

import csv
import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from econav.commands.sim import TRUTH_COLUMNS
from econav.errors import DecodeError
from econav.protocol.codec import FrameId, decode

TRUTH_DTYPE = np.dtype([(name, np.float64) for name in TRUTH_COLUMNS])
"""One float field per column of truth.csv, named as in TRUTH_COLUMNS: ``truth["x"]`` [m]."""

POSITION = ("x", "y", "z")
"""The truth's position columns [m]."""

WHEELS = ("wheel_fl", "wheel_fr", "wheel_rl", "wheel_rr")
"""The truth's measured wheel speed columns [rad/s]."""

BATTERY = "battery_j"
"""The truth's metered battery energy column [J], cumulative since the sim started."""


def read_truth(path: Path) -> np.ndarray:
    """truth.csv -> a structured array of TRUTH_DTYPE, one element per cycle; empty if none."""
    n = len(TRUTH_COLUMNS)
    if not path.exists():
        return np.zeros(0, dtype=TRUTH_DTYPE)
    with path.open(newline="") as f:
        rows = [r for r in csv.reader(f)][1:]
    good = []
    for r in rows:
        try:
            good.append([float(v) for v in r] if len(r) == n else None)
        except ValueError:  # a line cut by a kill
            good.append(None)
    kept = [tuple(r) for r in good if r is not None]
    return np.array(kept, dtype=TRUTH_DTYPE) if kept else np.zeros(0, dtype=TRUTH_DTYPE)


def metered_energy(truth: np.ndarray, start: int, end: int) -> float:
    """The plant's metered battery energy from the start of cycle ``start`` to the start of cycle
    ``end`` [J] (truth.csv's battery_j, the meter at the start of each cycle); cycles outside the
    record are clamped to its first or last row."""
    if len(truth) == 0 or end <= start:
        return 0.0
    at = np.interp([start, end], truth["cycle"], truth[BATTERY])
    return float(at[1] - at[0])


def columns(truth: np.ndarray, names: Iterable[str]) -> np.ndarray:
    """The named columns of a truth array as an (N, len(names)) float array."""
    return np.column_stack([truth[name] for name in names])


def read_frames(log: Path) -> list[tuple[int, bytes]]:
    """(CAN id, payload) of every frame in a python-can .log, in order (host timestamps dropped)."""
    import can

    frames: list[tuple[int, bytes]] = []
    if not log.exists():
        return frames
    with can.LogReader(log) as reader:
        messages = iter(reader)
        while True:
            try:
                m = next(messages)
            except StopIteration:
                break
            except ValueError:  # the last line, cut by a kill
                break
            frames.append((m.arbitration_id, bytes(m.data)))
    return frames


def read_json(path: Path) -> dict[str, Any]:
    """A process's JSON summary; empty if it wrote none (or a broken one)."""
    try:
        summary: dict[str, Any] = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return summary


def largest_speed(commands: Iterable[bytes]) -> float | None:
    """The largest |LeftSpeed| or |RightSpeed| among wheel command payloads [rad/s] (None: none);
    a payload that does not decode (corrupted: the driver refused it too) is skipped."""
    best: float | None = None
    for data in commands:
        try:
            sig = decode(FrameId.WHEEL_COMMAND, data)
        except DecodeError:
            continue
        best = max(best or 0.0, abs(sig["LeftSpeed"]), abs(sig["RightSpeed"]))
    return best
