"""``econav goal``: send a running controller a goal over Zenoh and report what it made of it."""

from __future__ import annotations

import argparse

HELP = (
    "send a running goal-conditioned controller a goal (Zenoh key econav/<robot>/goal) and print its answer"
)
MAX_WAIT_S = 3600.0
"""Longest --wait [s]."""
ANSWER_WAIT_S = 5.0
"""How long to wait for the controller's answer (its navigation telemetry) [s]."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("x", type=float, help="goal x [m]")
    p.add_argument("y", type=float, help="goal y [m]")
    p.add_argument("--robot", default="rover1", help="robot id in the keys")
    p.add_argument(
        "--connect", default="tcp/127.0.0.1:7447", metavar="ENDPOINT", help="the controller's Zenoh endpoint"
    )
    p.add_argument(
        "--wait", type=float, default=ANSWER_WAIT_S, metavar="S", help="seconds to wait for the answer"
    )


def run(args: argparse.Namespace) -> int:
    import json
    import math
    import threading
    import time

    from econav.cli import require_positive
    from econav.controller.telemetry import GOAL_TOPIC, check_robot, key, subscribe
    from econav.errors import CommandError

    if not (math.isfinite(args.x) and math.isfinite(args.y)):
        raise CommandError(f"the goal must be finite, got ({args.x}, {args.y})")
    require_positive(args, "wait")
    if args.wait > MAX_WAIT_S:
        raise CommandError(f"--wait {args.wait:g}: at most {MAX_WAIT_S:g} s")
    try:
        check_robot(args.robot)
    except ValueError as e:
        raise CommandError(f"--robot: {e}") from None
    goal = [args.x, args.y]
    answer: dict[str, object] = {}
    got = threading.Event()

    def on(topic: str, payload: dict[str, object]) -> None:
        if topic == "navigation" and payload.get("requested") == goal and payload.get("state") != "no goal":
            answer.update(payload)
            got.set()

    try:
        # the answer's key only: a subscriber of econav/<robot>/** would match the goal publisher
        # itself, and "a controller subscribes" could not be told
        session, _sub = subscribe(args.robot, on, connect=args.connect, topics="navigation")
    except ValueError as e:
        raise CommandError(str(e)) from e
    try:
        pub = session.declare_publisher(key(args.robot, GOAL_TOPIC))
        deadline = time.monotonic() + args.wait
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.02)  # until the controller's goal subscriber is reachable
        if not pub.matching_status.matching:
            raise CommandError(f"no controller subscribes to {key(args.robot, GOAL_TOPIC)} at {args.connect}")
        pub.put(json.dumps({"x": args.x, "y": args.y}))
        if not got.wait(max(deadline - time.monotonic(), 0.5)):
            raise CommandError("the controller did not answer (is its policy goal-conditioned?)")
    finally:
        session.close()
    if answer.get("state") == "refused":
        print(f"refused: {answer.get('reason')}")
        return 1
    print(f"accepted goal ({args.x}, {args.y}): {answer.get('state')}")
    return 0
