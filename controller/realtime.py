"""Real-time scheduling of the onboard loop thread: SCHED_FIFO, CPU affinity, locked memory.

:func:`enter` is called by the loop thread itself (:meth:`ControllerRunner.run
<econav.controller.runner.ControllerRunner.run>`) just before its first cycle, so the
threads started before it (Zenoh's, the telemetry queue's) and the planner's child process keep
normal priority; :func:`leave` puts the thread back as it was when the loop ends, however it
ends: no real-time thread outlives its loop.

* ``priority``: SCHED_FIFO at this priority (1-99) for the calling thread. Refused by the OS
  (no CAP_SYS_NICE and an ``RLIMIT_RTPRIO`` below it), :class:`~econav.errors.RealtimeError`
  says so and what grants it: never a silent fallback to normal priority.
* ``cpu``: the calling thread runs on this CPU only (``sched_setaffinity``).
* ``lock_memory``: ``mlockall(MCL_CURRENT | MCL_FUTURE)`` for the process where the OS permits it
  (CAP_IPC_LOCK or a large enough ``RLIMIT_MEMLOCK``); where it does not, the grant says why and
  the loop runs unlocked (a page fault costs a cycle a few microseconds to milliseconds; it is
  not a reason to refuse to drive).

Linux only; on another OS asking for any of these is a RealtimeError. The kernel throttles
SCHED_FIFO threads to ``kernel.sched_rt_runtime_us`` per second (950,000 by default), so even a
spinning real-time loop leaves the machine 5 %.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys
from dataclasses import dataclass
from typing import Final

from econav.errors import RealtimeError

MCL_CURRENT: Final = 1
MCL_FUTURE: Final = 2
"""mlockall flags (<sys/mman.h>, Linux)."""
MAX_PRIORITY: Final = 99
"""Highest SCHED_FIFO priority Linux has."""
GRANT_HELP: Final = (
    "run as root, or grant the user real-time priority: `ulimit -r 99` via /etc/security/limits.conf "
    "(`USER - rtprio 99`) or the binary `setcap cap_sys_nice+ep`"
)


@dataclass(frozen=True)
class RealtimeRequest:
    """What the loop thread asks for (``econav run --rt-priority N --cpu C``)."""

    priority: int | None = None
    """SCHED_FIFO priority, 1-99 (None: normal scheduling)."""
    cpu: int | None = None
    """The one CPU the loop thread runs on (None: any)."""
    lock_memory: bool = True
    """mlockall where permitted (only with a priority)."""

    def __post_init__(self) -> None:
        if self.priority is not None and (
            isinstance(self.priority, bool) or not 1 <= self.priority <= MAX_PRIORITY
        ):
            raise RealtimeError(
                f"real-time priority must be an integer 1-{MAX_PRIORITY}, got {self.priority!r}"
            )
        if self.cpu is not None and (isinstance(self.cpu, bool) or self.cpu < 0):
            raise RealtimeError(f"cpu must be a CPU number >= 0, got {self.cpu!r}")

    @property
    def wanted(self) -> bool:
        return self.priority is not None or self.cpu is not None


@dataclass(frozen=True)
class RealtimeGrant:
    """What the loop thread got, and how to put it back (:func:`leave`)."""

    priority: int | None
    cpu: int | None
    memory_locked: bool
    memory_note: str
    """Why memory is not locked ("" when it is or was not asked)."""
    _policy: int
    _param: int
    _affinity: frozenset[int]

    def summary(self) -> dict[str, object]:
        return {
            "rt_priority": self.priority,
            "cpu": self.cpu,
            "memory_locked": self.memory_locked,
            "memory_note": self.memory_note or None,
        }


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def _check_cpu(cpu: int) -> None:
    allowed = os.sched_getaffinity(0)
    if cpu not in allowed:
        raise RealtimeError(f"--cpu {cpu}: this process may run on CPUs {sorted(allowed)} only")


def enter(req: RealtimeRequest) -> RealtimeGrant:
    """Apply ``req`` to the calling thread (module docstring); returns what was granted.

    Raises:
        RealtimeError: the OS refuses the priority or the CPU, or is not Linux.
    """
    if not req.wanted:
        return RealtimeGrant(None, None, False, "", 0, 0, frozenset())
    if not sys.platform.startswith("linux"):
        raise RealtimeError(f"real-time scheduling and CPU affinity need Linux, not {sys.platform}")
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    affinity = frozenset(os.sched_getaffinity(0))
    if req.cpu is not None:
        _check_cpu(req.cpu)
        try:
            os.sched_setaffinity(0, {req.cpu})
        except OSError as e:
            raise RealtimeError(f"--cpu {req.cpu}: the OS refuses the affinity ({e.strerror})") from None
    if req.priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(req.priority))
        except PermissionError:
            if req.cpu is not None:
                os.sched_setaffinity(0, affinity)
            raise RealtimeError(
                f"--rt-priority {req.priority}: the OS refuses SCHED_FIFO to this user "
                f"(needs CAP_SYS_NICE or an rtprio limit of at least {req.priority}; "
                f"`ulimit -r` is {_rtprio_limit()}): {GRANT_HELP}"
            ) from None
    locked, note = False, ""
    if req.priority is not None and req.lock_memory:
        libc = _libc()
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
            locked = True
        else:
            err = ctypes.get_errno()
            note = (
                f"mlockall refused ({os.strerror(err)}): needs CAP_IPC_LOCK or `ulimit -l unlimited` "
                "(memlock in /etc/security/limits.conf)"
            )
    return RealtimeGrant(req.priority, req.cpu, locked, note, policy, param, affinity)


def leave(grant: RealtimeGrant) -> None:
    """Put the calling thread back to the scheduling and CPUs it had before :func:`enter`, and
    unlock memory it locked."""
    if grant.priority is not None:
        os.sched_setscheduler(0, grant._policy, os.sched_param(grant._param))
    if grant.cpu is not None:
        os.sched_setaffinity(0, grant._affinity)
    if grant.memory_locked:
        _libc().munlockall()


def _rtprio_limit() -> str:
    import resource

    soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
    return "unlimited" if soft == resource.RLIM_INFINITY else str(soft)


def current() -> dict[str, object]:
    """The calling thread's scheduling now: policy name, priority, CPUs."""
    names = {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_RR: "SCHED_RR"}
    policy = os.sched_getscheduler(0)
    return {
        "policy": names.get(policy, str(policy)),
        "priority": os.sched_getparam(0).sched_priority,
        "cpus": sorted(os.sched_getaffinity(0)),
    }
