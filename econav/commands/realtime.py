"""Options of the onboard loop thread's scheduling, shared by ``econav run``, ``demo`` and ``sil``."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from econav.controller.realtime import RealtimeRequest


def add_realtime_arguments(p: argparse.ArgumentParser) -> None:
    """--rt-priority, --cpu, --no-mlock: the loop thread's scheduling (also econav demo, sil)."""
    p.add_argument(
        "--rt-priority",
        type=int,
        metavar="N",
        help="run the loop thread SCHED_FIFO at priority N (1-99); refused with the reason if the OS "
        "does not permit it (root, CAP_SYS_NICE or an rtprio limit)",
    )
    p.add_argument("--cpu", type=int, metavar="C", help="pin the loop thread to CPU C")
    p.add_argument(
        "--no-mlock", action="store_true", help="with --rt-priority: do not lock the process's memory"
    )


def realtime_request(args: argparse.Namespace, probe: bool = False) -> RealtimeRequest:
    """The RealtimeRequest of --rt-priority/--cpu/--no-mlock; with ``probe`` also asked of the
    OS now (and given back), so that a refusal is a CommandError before anything starts."""
    from econav.controller.realtime import RealtimeRequest, enter, leave
    from econav.errors import CommandError, RealtimeError

    try:
        req = RealtimeRequest(args.rt_priority, args.cpu, not args.no_mlock)
        if probe and req.wanted:
            leave(enter(req))
    except RealtimeError as e:
        raise CommandError(str(e)) from None
    return req
