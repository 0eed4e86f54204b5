"""``econav telemetry``: a live terminal view of a controller's Zenoh telemetry."""

from __future__ import annotations

import argparse

HELP = "show a running controller's telemetry (pose, state, policy, energy, loop) in the terminal"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="rover1", help="robot id in the keys econav/<robot>/...")
    p.add_argument(
        "--connect",
        default="tcp/127.0.0.1:7447",
        metavar="ENDPOINT",
        help="the controller's or the drive's endpoint, as econav demo/sil print it (default: %(default)s)",
    )
    p.add_argument("--seconds", type=float, help="stop after this long (default: until Ctrl-C)")
    p.add_argument("--every", type=float, default=0.5, metavar="S", help="refresh period [s]")


def render(latest: dict[str, object]) -> str:
    """One screen of the latest value of each topic."""

    def get(topic: str) -> dict:  # type: ignore[type-arg]
        v = latest.get(topic)
        return v if isinstance(v, dict) else {}

    st, pose, pol, en, loop, cmd = (get(t) for t in ("status", "pose", "policy", "energy", "loop", "command"))
    nan = float("nan")
    goal = st.get("goal_distance")
    q = [round(v, 2) for v in pol.get("q_values") or []]
    lines = [
        f"cycle {st.get('cycle', '-')}  t {st.get('t') or 0:.2f} s  "
        f"{st.get('status', '-')}: {st.get('reason', '')}",
        f"pose  x {pose.get('x', nan):7.2f} m  y {pose.get('y', nan):7.2f} m  heading "
        f"{pose.get('heading', nan):6.2f} rad  speed {pose.get('speed', nan):5.2f} m/s",
        f"goal  {goal if goal is not None else nan:.2f} m away",
        f"policy action {pol.get('action_name', '-')}  Q {q}",
        f"command {cmd.get('mode', '-')}  left {cmd.get('left', 0):.2f}  "
        f"right {cmd.get('right', 0):.2f} rad/s",
        f"energy {en.get('estimated', 0.0):.2f} u over {en.get('path_length', 0.0):.2f} m (estimated)",
        f"battery {en.get('battery_j') or 0.0:.1f} J drawn"
        + (f", {en['battery_w']:.1f} W now" if en.get("battery_w") is not None else "")
        + (f", {en['battery_gaps']} gap(s)" if en.get("battery_gaps") else ""),
        f"loop  compute {1e3 * (loop.get('compute_s') or 0.0):.2f} ms  overruns {loop.get('overruns', 0)}",
    ]
    state = latest.get("state")
    if isinstance(state, dict):
        state = state.get("value")
    if isinstance(state, list):
        lines.append("state " + " ".join(f"{v:.3f}" for v in state))
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    import sys
    import threading
    import time

    from econav.errors import CommandError
    from econav.tomlfile import check_range
    from econav.viewer.endpoint import check_viewer_target, open_client, subscribe_on

    check_range(args.seconds, "--seconds", 0, lo_open=True, error=CommandError)
    check_range(args.every, "--every", 0, 3600, lo_open=True, error=CommandError)
    check_viewer_target(args.robot, args.connect)

    latest: dict[str, object] = {}
    lock = threading.Lock()

    def on(topic: str, payload: object) -> None:
        with lock:
            latest[topic] = payload

    end = time.monotonic() + args.seconds if args.seconds else float("inf")
    tty = sys.stdout.isatty()
    waiting = f"waiting for econav/{args.robot}/* on {args.connect} ..."
    session = None
    try:
        session = open_client(
            args.connect, None, lambda: print(waiting, flush=True), lambda: time.monotonic() >= end
        )
        _sub = subscribe_on(session, args.robot, on)
        while time.monotonic() < end:
            time.sleep(args.every)
            with lock:
                text = render(latest) if latest else waiting
            print(("\x1b[H\x1b[J" if tty else "") + text, flush=True)
    except (KeyboardInterrupt, TimeoutError):
        pass
    finally:
        if session is not None:
            session.close()
    return 0
