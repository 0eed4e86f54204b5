"""Fit the battery-energy model to metered drives and report its error on held-out worlds.

    python benchmarks/energy_model.py [--write] [--kinds desert forest rocky hills]
        [--train-seeds 1 2 3 4 5 6] [--test-seeds 20 21 22 23] [--cache DIR]

Drives: the true-pose tracker (training/tracker.py, two of its settings) drives the oracle's
shortest and minimum-ECEM routes, and the battery planner's route, from each world's default
start to its goal, in the training env whose plant meters the battery every physics step.
The fit (training/battery_fit.py) uses the drives on ``--train-seeds`` that reached the goal
(one that timed out spent most of its energy spinning its wheels on a slope, which no motion
model describes: fitted on every outcome, the held-out error rose from 5.1 % to 12.6 %); the
error is reported on the drives on ``--test-seeds`` that reached the goal, which the fit never
saw, two ways:

* ``driven``: the model applied to each held-out drive's own motion (1 s windows of its true
  path): how well the model explains the energy of a motion;
* ``planned``: the model applied to the planned route before driving it (straight segments,
  turns in place, :meth:`BatteryModel.route_energy`): what a planner sees.

Target: mean absolute error <= 10 % on held-out drives. ``--write`` stores the fit as the
package's controller/battery_model.json (with the command, drives and errors).
"""

from __future__ import annotations

import argparse
import pickle
import sys
import time
from pathlib import Path

import numpy as np

from econav.controller.battery_model import MODEL_FILE, BatteryModel
from econav.firmware_sim.worldgen import make_world
from econav.training.battery_fit import Windows, drive_windows, fit, route_prediction_error
from econav.training.env import EconavEnv, EnvConfig
from econav.training.oracle import plan
from econav.training.tracker import SWEEP, Drive, RouteTracker, drive, route_step_limit

DEFAULT_KINDS = ["desert", "forest", "rocky", "hills"]
SETTINGS = (SWEEP[0], SWEEP[-1])
"""Tracker settings each route is driven with (the sweep's first and last)."""


def routes(world, model: BatteryModel | None) -> dict[str, np.ndarray]:
    oracle = plan(world)
    out = {"shortest": oracle.shortest.points, "min_ecem": oracle.min_energy.points}
    if model is not None:
        from econav.controller.planner import plan_battery
        from econav.firmware_sim.maps import terrain_map

        out["battery"] = plan_battery(
            terrain_map(world), world.start, world.goal, model, world.start_yaw
        ).points
    return out


def collect(
    kind: str, seed: int, model: BatteryModel | None, cache: Path | None
) -> list[tuple[str, object, Drive, np.ndarray]]:
    path = cache / f"{kind}-{seed}-{'b' if model else 'n'}.pkl" if cache else None
    if path is not None and path.exists():
        return pickle.loads(path.read_bytes())
    world = make_world(kind, seed)
    out = []
    for name, pts in routes(world, model).items():
        env = EconavEnv(world, config=EnvConfig(t_max=route_step_limit(pts)))
        for params in SETTINGS:
            d = drive(env, RouteTracker(pts[:, :2], params))
            out.append((name, params, d, pts))
        env.close()
    if path is not None:
        path.write_bytes(pickle.dumps(out))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinds", nargs="+", default=DEFAULT_KINDS)
    ap.add_argument("--train-seeds", nargs="+", type=int, default=[1, 2, 3, 4, 5, 6])
    ap.add_argument("--test-seeds", nargs="+", type=int, default=[20, 21, 22, 23])
    ap.add_argument("--cache", type=Path, help="keep the drives here and reuse them")
    ap.add_argument("--write", action="store_true", help=f"store the fit as controller/{MODEL_FILE}")
    ap.add_argument(
        "--with-battery-route",
        action="store_true",
        help="also drive the battery planner's route (with the shipped model)",
    )
    args = ap.parse_args()
    if args.cache:
        args.cache.mkdir(parents=True, exist_ok=True)
    shipped = None
    if args.with_battery_route:
        from econav.controller.battery_model import load

        shipped = load()
    t0 = time.perf_counter()
    data: dict[str, list] = {"train": [], "test": []}
    for split, seeds in (("train", args.train_seeds), ("test", args.test_seeds)):
        for kind in args.kinds:
            for seed in seeds:
                for name, params, d, pts in collect(kind, seed, shipped, args.cache):
                    data[split].append((kind, seed, name, params, d, pts))
                print(
                    f"  {split} {kind} seed {seed}: {time.perf_counter() - t0:.0f} s",
                    file=sys.stderr,
                    flush=True,
                )
    worlds = {(k, s): make_world(k, s) for k, s, *_ in data["train"] + data["test"]}
    train = [r for r in data["train"] if r[4].outcome == "goal"]
    test = [r for r in data["test"] if r[4].outcome == "goal"]
    windows = Windows.concat([drive_windows(r[4], worlds[(r[0], r[1])]) for r in train])
    steps = Windows.concat([drive_windows(r[4], worlds[(r[0], r[1])], 1) for r in train])
    model = fit(windows, steps)
    print(
        f"fit on {len(train)} drives that reached the goal ({len(windows.energy)} windows of 1 s), "
        f"seeds {args.train_seeds}:"
    )
    for k, v in model.__dict__.items():
        print(f"  {k:<13} {v:10.4f}")
    print(
        f"\nheld-out drives (seeds {args.test_seeds}) that reached the goal: "
        f"{len(test)} of {len(data['test'])}"
    )
    head = ("world", "seed", "route", "look", "metered J", "driven", "err", "planned", "err")
    print("{:<8} {:>4} {:<9} {:>4} {:>9} {:>8} {:>6} {:>8} {:>6}".format(*head))
    rows = []
    for kind, seed, name, params, d, pts in test:
        w = worlds[(kind, seed)]
        win = drive_windows(d, w)
        driven = float(model.energy(win.planar, win.dz, win.dpsi, win.seconds, win.rolling_resistance).sum())
        planned = model.route_energy(pts, w.rolling_resistance, w.start_yaw)
        rows.append((kind, d.battery_j, driven, planned))
        e_driven, e_planned = (driven - d.battery_j) / d.battery_j, (planned - d.battery_j) / d.battery_j
        print(
            f"{kind:<8} {seed:>4} {name:<9} {params.lookahead_m:>4.1f} {d.battery_j:>9.1f} {driven:>8.1f} "
            f"{e_driven:>+6.1%} {planned:>8.1f} {e_planned:>+6.1%}"
        )
    metered = np.array([r[1] for r in rows])
    errors = {}
    print(f"\n{'world':<8} {'drives':>6} {'driven MAE':>10} {'planned MAE':>11}")
    for kind in [*args.kinds, "all"]:
        sel = np.array([kind in ("all", r[0]) for r in rows])
        if sel.any():
            e_d = route_prediction_error(np.array([r[2] for r in rows])[sel], metered[sel])
            e_p = route_prediction_error(np.array([r[3] for r in rows])[sel], metered[sel])
            errors[kind] = {"drives": int(sel.sum()), "driven_mae": e_d, "planned_mae": e_p}
            print(f"{kind:<8} {int(sel.sum()):>6} {e_d:>10.1%} {e_p:>11.1%}")
    print(f"\ntarget: mean absolute error <= 10 % on held-out drives ({time.perf_counter() - t0:.0f} s)")
    if args.write:
        out = Path(__file__).resolve().parents[1] / "controller" / MODEL_FILE
        meta = {
            "command": "python benchmarks/energy_model.py --write"
            + (f" --kinds {' '.join(args.kinds)}" if args.kinds != DEFAULT_KINDS else ""),
            "kinds": args.kinds,
            "train_seeds": args.train_seeds,
            "test_seeds": args.test_seeds,
            "train_drives": len(train),
            "windows": len(windows.energy),
            "held_out": errors,
        }
        out.write_text(model.to_json(meta))
        print(f"wrote {out}")


if __name__ == "__main__":
    main()
