"""``econav experiments``: run an experiment grid and write the paper's tables and figures."""

from __future__ import annotations

import argparse

HELP = "run a grid of algorithms x worlds x seeds (skipping finished cells) and write tables and figures"

MAX_JOBS = 256
"""Most local processes at once (each trains one cell)."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", metavar="EXPERIMENT.toml", help="e.g. configs/experiments/smoke.toml")
    p.add_argument("--jobs", type=int, default=1, help="cells run in parallel local processes")
    p.add_argument("--ray-address", metavar="ADDR", help="hand cells to a Ray cluster (extra [cluster])")
    p.add_argument("--results", default="results", metavar="DIR", help="results root (default results/)")
    p.add_argument("--worlds", nargs="+", metavar="W", help="run only these of the file's worlds")
    p.add_argument("--algos", nargs="+", metavar="A", help="run only these of the file's algorithms")
    p.add_argument(
        "--report-only", action="store_true", help="only rebuild tables and figures from done cells"
    )


def run(args: argparse.Namespace) -> int:
    from econav.errors import CommandError
    from econav.tomlfile import check_range
    from econav.training.experiments import load_experiment, report, run_experiment

    check_range(args.jobs, "--jobs", 1, MAX_JOBS, error=CommandError)
    exp = load_experiment(args.config, root=args.results)
    only = exp.only(args.worlds, args.algos)
    if args.report_only:
        report(exp)
    else:
        run_experiment(exp, jobs=args.jobs, ray_address=args.ray_address, cells=only)
    print(f"wrote {exp.out}/tables.md, tables.json and the figures")
    return 0
