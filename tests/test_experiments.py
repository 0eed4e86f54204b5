"""The experiment runner on the smoke grid: cells, skipping, tables and figures; PPO trains; a cell
that fails is reported while the others go on; cells' files as they travel from a Ray worker.
The fixture ``smoke`` (tests/conftest.py) is the smoke grid's run, copied for this module."""

import json
import shutil

import pytest

from econav.cli import main
from econav.errors import ExperimentError
from econav.training.experiments import cell_files, load_experiment, run_experiment, store_cell_files


def test_every_cell_is_trained_evaluated_and_tabulated(smoke):
    for w, a, s in smoke.cells():
        d = smoke.cell_dir(w, a, s)
        ev = json.loads((d / "eval.json").read_text())
        assert ev["episodes"] == 1 and ev["algo"] == a and len(ev["path"]) > 1
        assert (d / ("ppo.zip" if a == "ppo" else "checkpoint.pt")).exists()
        assert (d / "metrics.csv").read_text().startswith("episode,step,return")

    def strict(name):  # NaN / Infinity are not JSON
        raise AssertionError(f"tables.json holds {name}")

    tables = json.loads((smoke.out / "tables.json").read_text(), parse_constant=strict)
    assert set(tables["desert"]["rows"]) == {"dqn", "ad-dueling", "ppo"}
    assert tables["desert"]["oracle_min_energy"] == pytest.approx(5.493, abs=1e-3)
    # smoke.toml asks for no driven row (tests/test_tracker.py drives the route)
    assert not {"oracle_min_energy_driven", "oracle_min_energy_driven_length"} & set(tables["desert"])
    md = (smoke.out / "tables.md").read_text()
    assert "| ad-dueling | 1 |" in md and "| oracle min-energy |" in md
    assert "| oracle min-energy, driven |" not in md
    for fig in ("fig5_paths_desert.png", "fig6_rewards_desert.png"):
        assert (smoke.out / fig).stat().st_size > 10_000


def test_finished_cells_are_skipped(smoke):
    stamps = {c: (smoke.cell_dir(*c) / "eval.json").stat().st_mtime_ns for c in smoke.cells()}
    lines = []
    run_experiment(smoke, log=lines.append)
    assert lines[0] == "smoke: 3 cells, 3 done, 0 to run"
    assert stamps == {c: (smoke.cell_dir(*c) / "eval.json").stat().st_mtime_ns for c in smoke.cells()}


def test_bad_experiment_files_are_refused(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('algos = ["rainbow"]\nworlds = ["desert"]\nseeds = [0]\nsteps = 10\n')
    with pytest.raises(ExperimentError, match="unknown algos"):
        load_experiment(bad)
    bad.write_text('algos = ["dqn"]\nworlds = ["moon"]\nseeds = [0]\nsteps = 10\n')
    assert main(["experiments", str(bad)]) == 2
    assert "unknown worlds" in capsys.readouterr().err
    bad.write_text('algos = ["dqn"]\nworlds = ["desert"]\nseeds = [0]\n')
    with pytest.raises(ExperimentError, match="missing settings: steps"):
        load_experiment(bad)


def test_cells_can_be_selected(smoke, capsys):
    assert smoke.only(["desert"], ["ppo"]) == [("desert", "ppo", 0)]
    with pytest.raises(ExperimentError, match="not in the experiment"):
        smoke.only(["forest"], None)
    assert main(["experiments", "configs/experiments/smoke.toml", "--results", str(smoke.root),
                 "--algos", "dqn"]) == 0  # fmt: skip
    assert "1 cells, 1 done, 0 to run" in capsys.readouterr().out


def test_a_cell_that_raises_is_reported_and_the_others_go_on(smoke, tmp_path, capsys):
    exp = load_experiment("configs/experiments/smoke.toml", root=tmp_path)
    shutil.copytree(smoke.cell_dir("desert", "ppo", 0), exp.cell_dir("desert", "ppo", 0))
    exp.cell_dir("desert", "dqn", 0).mkdir(parents=True)
    (exp.cell_dir("desert", "dqn", 0) / "checkpoint.pt").write_bytes(b"not a checkpoint")
    assert main(["experiments", "configs/experiments/smoke.toml", "--results", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert "smoke: 3 cells, 1 done, 2 to run" in out
    assert "desert  dqn           seed 0: FAILED: CheckpointError: " in out
    assert "smoke: 1 of 2 cells failed:" in out
    assert (exp.cell_dir("desert", "ad-dueling", 0) / "eval.json").exists()  # the others went on
    assert not (exp.cell_dir("desert", "dqn", 0) / "eval.json").exists()
    tables = json.loads((exp.out / "tables.json").read_text())
    assert set(tables["desert"]["rows"]) == {"ad-dueling", "ppo"}


def test_cell_files_travel_whole_and_stay_inside_their_folder(smoke, tmp_path):
    files = cell_files(smoke.cell_dir("desert", "dqn", 0))
    assert {"checkpoint.pt", "eval.json", "metrics.csv", "summary.json"} <= set(files)
    store_cell_files(tmp_path / "copy", {**files, "sub/extra.txt": b"x"})
    assert cell_files(tmp_path / "copy") == {**files, "sub/extra.txt": b"x"}
    for bad in ("../escape", "/abs", "a/../../b", "", "a\\b"):
        with pytest.raises(ExperimentError, match="not a plain path"):
            store_cell_files(tmp_path / "refused", {bad: b"x"})
    assert not (tmp_path / "escape").exists() and not (tmp_path / "refused").exists()


@pytest.mark.parametrize(
    ("flag", "value", "message"),
    [
        ("--cpus-per-cell", "0", "--cpus-per-cell: must be an integer in [1, 256], got 0"),
        ("--retries", "-1", "--retries: must be an integer in [0, 20], got -1"),
    ],
)
def test_bad_cluster_flags_are_refused(flag, value, message, capsys):
    assert main(["experiments", "configs/experiments/smoke.toml", flag, value]) == 2
    assert message in capsys.readouterr().err
