"""``econav view``: watch a drive live, in Foxglove (its WebSocket protocol) or in a browser."""

from __future__ import annotations

import argparse

HELP = (
    "watch a running drive live: a Foxglove WebSocket server (3D scene, plots) and a web page, on "
    "127.0.0.1; attaches to a demo or SIL run without flags"
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from econav.commands.terrain import add_world_choice
    from econav.controller.telemetry import DEFAULT_ENDPOINT, DEFAULT_ROBOT

    p.add_argument("--robot", default=DEFAULT_ROBOT, help="robot id in the keys econav/<robot>/...")
    p.add_argument(
        "--connect",
        default=DEFAULT_ENDPOINT,
        metavar="ENDPOINT",
        help="the drive's telemetry endpoint, as econav demo/sil print it (default: %(default)s)",
    )
    p.add_argument(
        "--port", type=int, default=8765, help="Foxglove WebSocket port on 127.0.0.1 (0: any; default 8765)"
    )
    p.add_argument("--http-port", type=int, default=8766, help="the web page's port on 127.0.0.1 (0: any)")
    p.add_argument("--seconds", type=float, help="stop after this long (default: until Ctrl-C)")
    add_world_choice(p, default=None)
    p.add_argument(
        "--world-seed", type=int, help="with --world: draw this world when no SIL recorder serves one"
    )


def run(args: argparse.Namespace) -> int:
    import sys
    import time

    from econav.errors import CommandError
    from econav.tomlfile import check_range
    from econav.viewer.endpoint import check_viewer_target, open_client
    from econav.viewer.page import PageServer
    from econav.viewer.relay import Relay

    check_range(args.seconds, "--seconds", 0, lo_open=True, error=CommandError)
    for flag, port in (("--port", args.port), ("--http-port", args.http_port)):
        if not 0 <= port <= 65535:
            raise CommandError(f"{flag} must be a TCP port 0-65535, got {port}")
    check_viewer_target(args.robot, args.connect)
    world = None
    if args.world is not None:
        from econav.firmware_sim.worldgen import make_world
        from econav.viewer.world import WorldView

        world = WorldView.from_world(make_world(args.world, args.world_seed), run="--world")
    try:
        relay = Relay(args.robot, port=args.port, world=world)
    except Exception as e:  # the SDK raises its own error on a busy port
        raise CommandError(f"cannot serve the Foxglove WebSocket on 127.0.0.1:{args.port}: {e}") from e
    try:
        page = PageServer(relay, port=args.http_port)
    except OSError as e:
        relay.close()
        raise CommandError(f"cannot serve the page on 127.0.0.1:{args.http_port}: {e.strerror}") from e
    print(f"page      {page.url}", flush=True)
    print(
        f"foxglove  ws://127.0.0.1:{relay.port} (Foxglove: Open connection > Foxglove WebSocket)", flush=True
    )
    end = time.monotonic() + args.seconds if args.seconds else float("inf")
    session = None
    try:

        def waiting() -> None:
            print(f"waiting for econav/{args.robot}/* on {args.connect} ...", flush=True)

        try:
            session = open_client(args.connect, None, waiting, stop=lambda: time.monotonic() >= end)
        except TimeoutError:
            return 0
        relay.attach(session)
        print(f"attached to {args.connect}", flush=True)
        while time.monotonic() < end:
            time.sleep(0.25)
            relay.tick()
    except KeyboardInterrupt:
        pass
    finally:
        if session is not None:
            session.close()
        page.close()
        relay.close()
        print(f"relayed {relay.samples} samples", file=sys.stderr)
    return 0
