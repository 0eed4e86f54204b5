"""``econav bus``: the loopback socketcand-compatible CAN hub."""

from __future__ import annotations

import argparse

from econav.protocol.bus import HUB_HOST, HUB_PORT

HELP = "run the loopback CAN hub (socketcand protocol, 127.0.0.1 only) with optional logging and faults"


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


def run(args: argparse.Namespace) -> int:
    import logging
    from pathlib import Path

    from econav.errors import CommandError
    from econav.firmware_sim.canhub import Faults, run_hub

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    try:
        every, length = args.delay_bursts or (0.0, 0.0)
        faults = Faults(
            drop=args.drop,
            delay_ms=args.delay,
            corrupt=args.corrupt,
            burst_every_s=every,
            burst_s=length,
            seed=args.seed,
        )
    except ValueError as e:
        raise CommandError(str(e)) from e
    import math

    if args.log and Path(args.log).suffix.lower() not in (".log", ".asc", ".blf", ".csv", ".txt"):
        raise CommandError(f"--log {args.log}: use a .log (candump), .asc, .blf or .csv file")
    if args.log and not Path(args.log).resolve().parent.is_dir():
        raise CommandError(f"--log {args.log}: the folder {Path(args.log).resolve().parent} does not exist")
    if not (math.isfinite(args.status_every) and args.status_every >= 0):
        raise CommandError(f"--status-every must be >= 0, got {args.status_every}")
    if args.max_seconds is not None and not args.max_seconds > 0:
        raise CommandError(f"--max-seconds must be > 0, got {args.max_seconds}")
    if not 0 <= args.port <= 65535:
        raise CommandError(f"--port must be 0..65535, got {args.port}")
    try:
        stats = run_hub(args.port, faults, args.log, args.max_seconds, args.status_every or None)
    except OSError as e:
        raise CommandError(f"cannot listen on 127.0.0.1:{args.port}: {e}") from e
    print(f"econav bus: {stats.line(1.0).split('  ', 1)[1]}")
    return 0
