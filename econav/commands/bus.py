"""``econav bus``: the loopback socketcand-compatible CAN hub."""

from __future__ import annotations

import argparse
import math

from econav.errors import CommandError
from econav.protocol.bus import HUB_HOST, HUB_PORT

HELP = "run the loopback CAN hub (socketcand protocol, 127.0.0.1 only) with optional logging and faults"

LOG_SUFFIXES = (".log", ".asc", ".blf", ".csv", ".txt")
"""Traffic log formats python-can writes, by file suffix."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--port", type=int, default=HUB_PORT, help=f"TCP port on {HUB_HOST} (default {HUB_PORT}; 0 = any)"
    )
    p.add_argument("--log", metavar="FILE", help="write all traffic here (.log candump, .asc, .blf, .csv)")
    p.add_argument("--drop", type=float, default=0.0, metavar="P", help="drop each frame with probability P")
    p.add_argument(
        "--delay", type=float, default=0.0, metavar="MS", help="delay every frame by MS milliseconds"
    )
    p.add_argument(
        "--corrupt", type=float, default=0.0, metavar="P", help="flip one bit of a frame with probability P"
    )
    p.add_argument(
        "--delay-bursts",
        nargs=2,
        type=float,
        metavar=("EVERY_S", "LENGTH_S"),
        help="apply --delay only for LENGTH_S at the start of every EVERY_S seconds",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the fault injection")
    p.add_argument("--max-seconds", type=float, help="stop by itself after this long")
    p.add_argument(
        "--status-every", type=float, default=10.0, metavar="S", help="status line period [s] (0 = off)"
    )
    p.add_argument(
        "--grace",
        type=float,
        metavar="S",
        help="on Ctrl-C or SIGTERM, keep forwarding for up to S seconds while clients remain (default 1.0)",
    )


def check_number(flag: str, v: float, low: float, high: float = math.inf, strict: bool = False) -> None:
    """CommandError naming ``flag`` unless ``v`` is finite and ``low <= v <= high``
    (``low < v`` when ``strict``)."""
    if math.isfinite(v) and (v > low if strict else v >= low) and v <= high:
        return
    span = f"in [{low:g}, {high:g}]" if math.isfinite(high) else f"{'>' if strict else '>='} {low:g}"
    raise CommandError(f"{flag} must be a finite number {span}, got {v}")


def check_arguments(args: argparse.Namespace) -> None:
    """CommandError naming the first flag whose value the hub cannot use."""
    from pathlib import Path

    if not 0 <= args.port <= 65535:
        raise CommandError(f"--port must be 0..65535, got {args.port}")
    check_number("--drop", args.drop, 0.0, 1.0)
    check_number("--corrupt", args.corrupt, 0.0, 1.0)
    check_number("--delay", args.delay, 0.0)
    if args.delay_bursts is not None:
        every, length = args.delay_bursts
        check_number("--delay-bursts EVERY_S", every, 0.0, strict=True)
        check_number("--delay-bursts LENGTH_S", length, 0.0, every)
    if args.max_seconds is not None:
        check_number("--max-seconds", args.max_seconds, 0.0, strict=True)
    check_number("--status-every", args.status_every, 0.0)
    if args.grace is not None:
        check_number("--grace", args.grace, 0.0)
    if args.log and Path(args.log).suffix.lower() not in LOG_SUFFIXES:
        raise CommandError(f"--log {args.log}: use a .log (candump), .asc, .blf or .csv file")
    if args.log and not Path(args.log).resolve().parent.is_dir():
        raise CommandError(f"--log {args.log}: the folder {Path(args.log).resolve().parent} does not exist")


def run(args: argparse.Namespace) -> int:
    import logging

    from econav.firmware_sim.canhub import SHUTDOWN_GRACE_S, Faults, run_hub

    check_arguments(args)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    every, length = args.delay_bursts or (0.0, 0.0)
    faults = Faults(
        drop=args.drop,
        delay_ms=args.delay,
        corrupt=args.corrupt,
        burst_every_s=every,
        burst_s=length,
        seed=args.seed,
    )
    grace = SHUTDOWN_GRACE_S if args.grace is None else args.grace
    try:
        stats = run_hub(args.port, faults, args.log, args.max_seconds, args.status_every or None, grace)
    except OSError as e:
        raise CommandError(f"cannot listen on 127.0.0.1:{args.port}: {e}") from e
    print(f"econav bus: {stats.line(1.0).split('  ', 1)[1]}")
    return 0
