"""``econav experiments``: run an experiment grid and write the paper's tables and figures."""

from __future__ import annotations

import argparse

HELP = "run a grid of algorithms x worlds x seeds (skipping finished cells) and write tables and figures"

MAX_JOBS = 256
"""Most local processes at once (each trains one cell)."""

MAX_CPUS_PER_CELL = 256
"""Most CPUs one cell may ask for."""

MAX_RETRIES = 20
"""Most times a cell whose worker died is run again."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", metavar="EXPERIMENT.toml", help="e.g. configs/experiments/smoke.toml")
    p.add_argument("--jobs", type=int, default=1, help="cells run in parallel local processes")
    p.add_argument(
        "--ray-address",
        metavar="ADDR",
        help="hand cells to a Ray cluster (HOST:PORT of its head, 'auto', or 'local'; extra [cluster]); "
        "each cell's files come back into --results",
    )
    p.add_argument(
        "--cpus-per-cell",
        type=int,
        default=1,
        metavar="N",
        help="CPUs Ray reserves for each cell, and torch's threads in it (default 1)",
    )
    p.add_argument(
        "--retries",
        type=int,
        default=2,
        metavar="N",
        help="with --ray-address: times a cell whose worker or node died is run again (default 2); "
        "a cell that raises is reported, not retried",
    )
    p.add_argument("--results", default="results", metavar="DIR", help="results root (default results/)")
    p.add_argument("--worlds", nargs="+", metavar="W", help="run only these of the file's worlds")
    p.add_argument("--algos", nargs="+", metavar="A", help="run only these of the file's algorithms")
    p.add_argument(
        "--report-only", action="store_true", help="only rebuild tables and figures from done cells"
    )


def run(args: argparse.Namespace) -> int:
    """0 when every cell is done; 1 when some failed (each printed with its error; the tables
    hold the others)."""
    from econav.errors import CommandError
    from econav.tomlfile import check_range
    from econav.training.experiments import load_experiment, report, run_experiment

    check_range(args.jobs, "--jobs", 1, MAX_JOBS, error=CommandError)
    check_range(args.cpus_per_cell, "--cpus-per-cell", 1, MAX_CPUS_PER_CELL, error=CommandError)
    check_range(args.retries, "--retries", 0, MAX_RETRIES, error=CommandError)
    exp = load_experiment(args.config, root=args.results)
    only = exp.only(args.worlds, args.algos)
    failed = []
    if args.report_only:
        report(exp)
    else:
        failed = run_experiment(
            exp,
            jobs=args.jobs,
            ray_address=args.ray_address,
            cells=only,
            cpus_per_cell=args.cpus_per_cell,
            retries=args.retries,
            progress=True,
        )
    print(f"wrote {exp.out}/tables.md, tables.json and the figures")
    return 1 if failed else 0
