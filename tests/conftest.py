"""Fixtures shared by test files."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from econav.training.experiments import Experiment

SMOKE = Path(__file__).resolve().parents[1] / "configs" / "experiments" / "smoke.toml"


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
