"""The SIL's child processes (``python -m econav ...``, each with its own ``<name>.out``), all
stopped when the run ends, and the waits that tell when one is ready: a port listening, a
line in its output."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_port(port: int, proc: subprocess.Popen[bytes] | None = None, timeout: float = 20.0) -> None:
    """Until something listens on 127.0.0.1:port; RuntimeError if ``proc`` exits first."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            what = proc.args[3] if isinstance(proc.args, list) and len(proc.args) > 3 else proc.args
            raise RuntimeError(f"{what!s} exited early (rc {proc.returncode})")
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return
        time.sleep(0.05)
    raise TimeoutError(f"nothing listening on 127.0.0.1:{port}")


def wait_line(path: Path, text: str, proc: subprocess.Popen[bytes], timeout: float = 30.0) -> None:
    """Until ``path`` (the controller's output) holds ``text``; RuntimeError if ``proc`` exits first."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors="replace"):
            return
        if proc.poll() is not None:
            text = path.read_text(errors="replace") if path.exists() else ""
            lines = [x.strip() for x in text.splitlines() if x.strip()]
            why = lines[-1] if lines else "it wrote nothing"
            raise RuntimeError(f"the controller exited before it was ready: {why}")
        time.sleep(0.05)
    raise TimeoutError(f"no {text!r} in {path}")


class Processes:
    """Child processes that are all stopped (TERM, then KILL) when the block ends; each one's
    exit is recorded: its code and whether it ended by itself or was ended by the run."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self._ended_by_run: set[str] = set()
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

    def kill(self, name: str) -> None:
        """SIGKILL ``name`` now (a fault the scenario injects)."""
        p = self.procs[name]
        if p.poll() is None:
            self._ended_by_run.add(name)
            p.kill()

    def stop(self, name: str, timeout: float = 10.0) -> None:
        p = self.procs.get(name)
        if p is None or p.poll() is not None:
            return
        self._ended_by_run.add(name)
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

    def exits(self) -> dict[str, dict[str, Any]]:
        """Each process's exit: ``rc`` (negative: the signal), ``by_itself`` (it ended before the
        run ended it) and, for one that ended by itself with an error, ``last_line``: the last
        line of its output (the error it died with). Call after :meth:`stop_all`."""
        report: dict[str, dict[str, Any]] = {}
        for name, p in self.procs.items():
            by_itself = name not in self._ended_by_run
            entry: dict[str, Any] = {"rc": p.poll(), "by_itself": by_itself}
            if by_itself and p.returncode:
                path = self.out / f"{name}.out"
                text = path.read_text(errors="replace") if path.exists() else ""
                lines = [x.strip() for x in text.splitlines() if x.strip()]
                entry["last_line"] = lines[-1] if lines else "it wrote nothing"
            report[name] = entry
        return report
