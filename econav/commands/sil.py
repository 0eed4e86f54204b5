"""``econav sil``: run a software-in-the-loop scenario file and check what it expects."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

HELP = "run a SIL scenario (TOML: world, policy, mode, faults, expectations) in separate processes"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", metavar="SCENARIO.toml")
    p.add_argument("--out", metavar="DIR", help="run folder (default: runs/sil-<name>-<time>)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument(
        "--start-timeout",
        type=float,
        metavar="S",
        help="how long each process may take to join the bus [s] (default: the scenario's start_timeout_s)",
    )
    from econav.commands.canbus import add_can_arguments
    from econav.commands.demo import DRIVE_BUS_TITLE
    from econav.commands.realtime import add_realtime_arguments

    add_realtime_arguments(p)
    add_can_arguments(p, DRIVE_BUS_TITLE)


def print_summary(s: dict[str, Any], out: Path) -> None:
    def fmt(v: Any, spec: str = ".2f") -> str:
        return "-" if v is None else format(v, spec)

    loop = s.get("loop") or {}
    compute = loop.get("compute") or {}
    print(f"\n{s['scenario']}: {s['outcome']} ({s['reason']}) after {s['sim_time_s']:.1f} s of sim time")
    bus = s.get("bus") or {}
    if not bus.get("hub", True):
        from econav.commands.canbus import describe

        joined = describe({k: v for k, v in bus.items() if k != "hub"})
        print(f"  bus: {joined} (no hub; can.log written by the SIL's own reader)")
    print(f"  energy: {fmt(s['energy_true_u'])} u true, {fmt(s['energy_estimated_u'])} u estimated; "
          f"oracle minimum {fmt(s['oracle_min_energy_u'])} u (x{fmt(s['energy_ratio'])})")  # fmt: skip
    bat = s.get("battery") or {}
    if bat.get("metered_j") is not None:
        gaps = f", {bat['gaps']} gap(s) ({bat['unmetered_s']:.1f} s unmetered)" if bat.get("gaps") else ""
        error = "-" if bat.get("error") is None else f"{bat['error']:+.2%}"
        print(f"  battery: {bat['metered_j']:.1f} J metered, {bat['ledger_j']:.1f} J by the controller's "
              f"ledger ({error}) over its {bat['span_s']:.1f} s{gaps}; "
              f"{fmt(bat['metered_run_j'], '.1f')} J over the whole run")  # fmt: skip
    elif bat.get("metered_run_j") is not None:
        print(f"  battery: {bat['metered_run_j']:.1f} J metered over the whole run; no controller ledger")
    print(f"  path {s['path_length_m']:.2f} m, ends {fmt(s['true_goal_distance_m'])} m from the goal; "
          f"max wheel {s['max_wheel_speed_rad_s']:.2f} rad/s, "
          f"max ground speed {s['max_ground_speed_m_s']:.2f} m/s")  # fmt: skip
    print(f"  loop: {loop.get('cycles', 0)} cycles, {loop.get('overruns', 0)} overruns, compute p50 "
          f"{fmt(compute.get('p50_ms'))} ms p99 {fmt(compute.get('p99_ms'))} ms")  # fmt: skip
    rt = s.get("realtime")
    if rt:
        got = "granted" if rt["granted"] else f"NOT granted ({rt['refused'] or 'see controller.out'})"
        print(f"  real time: asked {rt['asked']}, {got}; memory locked: {rt['memory_locked']}")
    driver = s.get("driver") or {}
    rejected = {k: v for k, v in (driver.get("commands") or {}).items() if k != "accepted" and v}
    print(f"  rejected frames: controller {s.get('controller_rejected_frames') or {}}, driver {rejected}")
    est = s.get("estimator")
    if est and est.get("position_rmse_m") is not None:
        print(f"  estimator vs truth over {est['cycles']} cycles: "
              f"position RMSE {est['position_rmse_m']:.3f} m "
              f"(raw GPS {est['raw_gps_rmse_m']:.3f} m), heading {est['heading_rmse_rad']:.4f} rad "
              f"(raw compass {est['raw_compass_rmse_rad']:.4f} rad)")  # fmt: skip
    for c in s["checks"]:
        print(f"  {'ok  ' if c['ok'] else 'FAIL'} {c['name']}: {c['detail']}")
    print(f"  run folder {out}: {', '.join(s['files'])}")


def run(args: argparse.Namespace) -> int:
    import json
    import time

    from econav.errors import CommandError, PolicyError
    from econav.sil import load_scenario, run_scenario

    scn = load_scenario(args.scenario)
    from dataclasses import replace

    from econav.commands.demo import drive_bus
    from econav.commands.realtime import realtime_request
    from econav.tomlfile import check_range

    bus = drive_bus(args)
    if args.start_timeout is not None:
        check_range(args.start_timeout, "--start-timeout", 0, lo_open=True, error=CommandError)
        scn = replace(scn, start_timeout_s=args.start_timeout)
    rt = realtime_request(args, probe=True)  # given here, a refusal is an error, not a note
    if rt.priority is not None:
        scn = replace(scn, rt_priority=rt.priority)
    if rt.cpu is not None:
        scn = replace(scn, cpu=rt.cpu)
    if not scn.policy_path.is_file():
        raise CommandError(f"{args.scenario} policy: no policy file {scn.policy_path}")
    out = Path(args.out or f"runs/sil-{scn.name}-{time.strftime('%Y%m%d-%H%M%S')}")
    try:
        summary = run_scenario(scn, out, progress=None if args.json else print, bus=bus)
    except PolicyError as e:
        raise CommandError(f"refusing to drive: {e}") from e
    except RuntimeError as e:  # a process of the run exited at once (its own message says why)
        raise CommandError(f"{e} (see {out})") from e
    if args.json:
        print(json.dumps(summary, indent=2, allow_nan=False))
    else:
        print_summary(summary, out)
    return 0 if summary["passed"] else 1
