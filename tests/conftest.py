"""Fixtures shared by test files."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from econav.training.experiments import Experiment

SMOKE = Path(__file__).resolve().parents[1] / "configs" / "experiments" / "smoke.toml"
LONGEST_FIRST = (
    "hil_tests/test_socketcan.py",
    "hil_tests/test_sil.py",
    "tests/test_experiments.py",
    "tests/test_ray_cluster.py",
    "tests/test_dqn.py",
    "tests/test_goal_task.py",
    "tests/test_packaging.py",
    "hil_tests/test_viewer_live.py",
)
"""The files that take minutes, longest first (`pytest --durations=0`), before the rest: with
``pytest -n 2 --dist loadgroup --no-loadscope-reorder`` the workers take files in this order,
so the SocketCAN VM's test (``test_socketcan_suite_in_the_vm``, ECONAV_VCAN_VM=1: ~15 minutes
of qemu) starts at once beside the SIL scenarios (~8 minutes), and short files fill the end."""


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """LONGEST_FIRST's files first, in that order (the VM's test first of its file); the rest in
    their order."""

    def key(item: pytest.Item) -> tuple[int, bool]:
        path = item.nodeid.split("::")[0]
        rank = LONGEST_FIRST.index(path) if path in LONGEST_FIRST else len(LONGEST_FIRST)
        return rank, not item.name.startswith("test_socketcan_suite_in_the_vm")

    items.sort(key=key)  # stable: the order within each file stays


@pytest.fixture(scope="session")
def smoke_grid_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The results folder of the smoke grid (configs/experiments/smoke.toml) run on this machine,
    once a session (~45 s; test_experiments and test_ray_cluster both judge against it). Tests
    use a module's copy (:func:`smoke`), never this folder."""
    from econav.training.experiments import load_experiment, run_experiment

    root = tmp_path_factory.mktemp("smoke-grid")
    run_experiment(load_experiment(SMOKE, root=root), log=lambda _: None)
    return root


@pytest.fixture(scope="module")
def smoke(smoke_grid_run: Path, tmp_path_factory: pytest.TempPathFactory) -> Experiment:
    """The smoke grid's run, copied for one test module (to read and to write)."""
    from econav.training.experiments import load_experiment

    root = tmp_path_factory.mktemp("smoke")
    shutil.copytree(smoke_grid_run, root, dirs_exist_ok=True)
    return load_experiment(SMOKE, root=root)
