import json

import pytest

from econav.cli import COMMANDS, main


def write(tmp_path, text, name="path.csv"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def test_energy_prints_total_and_stats(tmp_path, capsys):
    path = write(tmp_path, "x,y,z\n0,0,0\n1,0,0\n2,0,1\n3,0,0.5\n")
    assert main(["energy", path]) == 0
    out = capsys.readouterr().out
    assert "total energy" in out and "path length" in out


def test_energy_json(tmp_path, capsys):
    path = write(tmp_path, "z,x,y,note\n0,0,0,a\n1,1,0,b\n")  # any column order, extra columns ignored
    assert main(["energy", path, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["segments"] == 1
    assert report["total_energy_u"] == pytest.approx(2**0.5 * 25.0)
    assert report["path_length_m"] == pytest.approx(2**0.5)


def test_energy_rolling_resistance_variant(tmp_path, capsys):
    path = write(tmp_path, "x,y,z\n0,0,0\n10,0,0\n")
    assert main(["energy", path, "--json", "--base-per-m", "0.5"]) == 0
    assert json.loads(capsys.readouterr().out)["total_energy_u"] == pytest.approx(5.0)


@pytest.mark.parametrize(
    "text, message",
    [
        ("x,y\n0,0\n1,1\n", "line 1: header lacks column(s) z"),
        ("x,y,z\n0,0,0\n1,abc,0\n", "line 3: column y is not a number: 'abc'"),
        ("x,y,z\n0,0,0\n", "at least 2 points, found 1"),
        ("x,y,z\n0,0,0\n1,0,nan\n", "line 3: column z is not finite: 'nan'"),
        ("x,y,z\n0,0,0\n1,0\n", "line 3: expected 3 columns, found 2"),
        ("", "empty file"),
        ("x,y,z,z\n0,0,0,0\n1,0,0,0\n", "column(s) z appear more than once"),
    ],
)
def test_energy_malformed_file_exits_2_naming_the_problem(tmp_path, capsys, text, message):
    path = write(tmp_path, text)
    assert main(["energy", path]) == 2
    err = capsys.readouterr().err
    assert message in err
    assert "Traceback" not in err


def test_energy_missing_file(tmp_path, capsys):
    assert main(["energy", str(tmp_path / "nope.csv")]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_energy_steep_descent_error_mode(tmp_path, capsys):
    path = write(tmp_path, "x,y,z\n0,0,2\n1,0,0\n")
    assert main(["energy", path, "--steep-descent", "error"]) == 2
    assert "steeper than 45 deg" in capsys.readouterr().err


def test_energy_refuses_negative_rate(tmp_path, capsys):
    path = write(tmp_path, "x,y,z\n0,0,0\n1,0,0\n")
    assert main(["energy", path, "--eta-us", "-1"]) == 2
    assert "--eta-us" in capsys.readouterr().err


def test_help_lists_every_command(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for name in COMMANDS:
        assert name in out


@pytest.mark.parametrize("name", list(COMMANDS))
def test_each_command_has_help(name, capsys):
    with pytest.raises(SystemExit) as e:
        main([name, "--help"])
    assert e.value.code == 0
    assert "usage: econav " + name in capsys.readouterr().out


def test_energy_accepts_a_byte_order_mark(tmp_path, capsys):
    p = tmp_path / "bom.csv"
    p.write_bytes("x,y,z\n0,0,0\n1,0,1\n".encode("utf-8-sig"))
    assert main(["energy", str(p), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["segments"] == 1


@pytest.mark.parametrize(
    "argv, message",
    [
        (["terrain", "--world", "desert", "--png", "out.txt"], "must end in .png"),
        (["terrain", "--world", "desert", "--png", "{file}/x.png"], "error: "),
        (["oracle", "--world", "desert", "--csv", "{file}/p"], "Not a directory"),
        (
            ["terrain", "--world", "desert", "--seed", "-3"],
            "--seed: must be an integer in [0, 2**32), got -3",
        ),
    ],
)
def test_bad_output_paths_and_seeds_exit_2(tmp_path, argv, message, capsys):
    a_file = tmp_path / "a_file"
    a_file.write_text("not a folder")
    assert main([a.format(file=a_file) for a in argv]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
