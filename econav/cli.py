"""The ``econav`` command line: one subcommand per job, each with its own ``--help``.

Subcommand modules in :mod:`econav.commands` import only the standard library at module level,
so ``econav --help`` works on the base install; a command whose extra is not installed says
which one to install.
"""

from __future__ import annotations

import argparse
import importlib
import math
import signal
import sys
import threading
from collections.abc import Sequence

from econav import __version__
from econav.errors import CommandError, EconavError

COMMANDS: dict[str, str] = {
    "energy": "econav.commands.energy",
    "terrain": "econav.commands.terrain",
    "map": "econav.commands.map",
    "oracle": "econav.commands.oracle",
    "bus": "econav.commands.bus",
    "sim": "econav.commands.sim",
    "train": "econav.commands.train",
    "evaluate": "econav.commands.evaluate",
    "export": "econav.commands.export",
    "validate": "econav.commands.validate",
    "keygen": "econav.commands.keygen",
    "run": "econav.commands.run",
    "demo": "econav.commands.demo",
    "sil": "econav.commands.sil",
    "experiments": "econav.commands.experiments",
    "telemetry": "econav.commands.telemetry",
    "goal": "econav.commands.goal",
    "view": "econav.commands.view",
}
"""Subcommand name -> module with ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``."""

EXTRA_OF_MODULE: dict[str, str] = {
    "pybullet": "sim",
    "pybullet_utils": "sim",
    "scipy": "sim",
    "matplotlib": "sim",
    "gymnasium": "train",
    "torch": "train",
    "tqdm": "train",
    "onnx": "train",
    "stable_baselines3": "train",
    "mcap": "sim",
    "ray": "cluster",
    "foxglove": "sim",
}
"""Third-party module -> the econav extra that installs it."""


def require_positive(args: argparse.Namespace, *names: str) -> None:
    """CommandError unless each named option is unset (None) or a finite number > 0."""
    for name in names:
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and v > 0):
            raise CommandError(f"--{name.replace('_', '-')} must be a finite number > 0, got {v}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="econav", description="Energy-aware navigation for a Pioneer 3-AT class rover."
    )
    parser.add_argument("--version", action="version", version=f"econav {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, module_name in COMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_module=module)
    return parser


_signalled: list[int] = []
"""The stop signals a command received (first first)."""


def _interrupt_once(signum: int, _frame: object) -> None:
    """The first SIGINT or SIGTERM raises KeyboardInterrupt; later ones are only noted, so a
    command's clean-up (stopping its children, writing its summary) is never cut short."""
    _signalled.append(signum)
    if len(_signalled) == 1:
        raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit code (0 ok, 1 a check failed, 2 bad input or usage).

    SIGTERM stops a command as Ctrl-C does (KeyboardInterrupt), once: a second signal (a second
    Ctrl-C, or ``timeout`` forwarding one) does not interrupt the clean-up, so what the command
    recorded is kept and its child processes are stopped. Commands with their own shutdown
    install their own handler.
    """
    args = build_parser().parse_args(argv)
    _signalled.clear()
    saved = {}
    if threading.current_thread() is threading.main_thread():  # signals go to it alone
        for sig, default in ((signal.SIGTERM, signal.SIG_DFL), (signal.SIGINT, signal.default_int_handler)):
            if signal.getsignal(sig) is default:
                saved[sig] = signal.signal(sig, _interrupt_once)
    try:
        return _run(args)
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)


def _run(args: argparse.Namespace) -> int:
    """The command, with econav's errors as exit code 2 and its message."""
    try:
        return int(args._module.run(args))
    except EconavError as e:  # a refused input (econav.errors): its message says which and why
        print(f"econav {args.command}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # a file or socket the user named cannot be used
        where = f" {e.filename}" if getattr(e, "filename", None) else ""
        print(f"econav {args.command}: error:{where}: {e.strerror or e}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as e:
        top = (e.name or "").split(".")[0]
        if top in EXTRA_OF_MODULE:
            extra = EXTRA_OF_MODULE[top]
            print(
                f"econav {args.command}: error: needs the [{extra}] extra (module {top!r} is missing): "
                f"pip install 'econav[{extra}]'",
                file=sys.stderr,
            )
            return 2
        raise
    except KeyboardInterrupt:
        print(f"econav {args.command}: interrupted", file=sys.stderr)
        return 130
