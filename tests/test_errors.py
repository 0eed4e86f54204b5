import inspect

import pytest

import econav.errors
from econav.cli import main
from econav.errors import ConfigError, EconavError
from econav.tomlfile import from_table, read_toml


def test_every_econav_exception_is_beneath_the_root():
    classes = [
        c for _, c in inspect.getmembers(econav.errors, inspect.isclass) if c.__module__ == "econav.errors"
    ]
    assert len(classes) >= 11
    for cls in classes:
        assert issubclass(cls, EconavError), cls
        assert cls.__doc__, cls


@pytest.mark.parametrize(
    ("content", "says"),
    [(b"\xff\xfe\x00binary", "not a text file"), (b"lr = [", "not TOML"), (None, "No such file")],
)
def test_read_toml_names_the_file_and_the_problem(tmp_path, content, says):
    path = tmp_path / "cfg.toml"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(ConfigError, match=says) as e:
        read_toml(path)
    assert str(path) in str(e.value)


def test_from_table_names_unknown_keys():
    from econav.training.agent import DQNConfig

    with pytest.raises(ConfigError, match=r"cfg\.toml: unknown settings: learning_rate"):
        from_table(DQNConfig, {"learning_rate": 0.1}, "cfg.toml")


@pytest.mark.parametrize("command", ["sil", "experiments", "train --config"])
def test_binary_files_are_refused_with_exit_2(tmp_path, capsys, command):
    bad = tmp_path / "bad.toml"
    bad.write_bytes(bytes(range(256)))
    args = [*command.split(), str(bad)]
    if command.startswith("train"):
        args += ["--out", str(tmp_path / "run")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "not a text file" in err and "bad.toml" in err and "Traceback" not in err
