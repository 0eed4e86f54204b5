import json

from econav.cli import main


def test_train_then_evaluate(tmp_path, capsys):
    cfg = tmp_path / "fast.toml"
    cfg.write_text("learning_starts = 100\nbuffer_size = 1000\ntarget_update = 100\n")
    out = tmp_path / "run"
    args = ["train", "--algo", "dqn", "--world", "forest", "--steps", "250", "--out", str(out)]
    assert main([*args, "--config", str(cfg), "--no-progress"]) == 0
    assert json.loads(capsys.readouterr().out)["steps"] == 250
    assert main(["evaluate", "--policy", str(out / "checkpoint.pt"), "--episodes", "2", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["world"] == "forest" and result["episodes"] == 2
    assert sum(result["outcomes"].values()) == 2
    assert result["oracle_min_energy"] > 0


def test_train_and_evaluate_refuse_bad_input(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("lr = [")
    assert main(["train", "--out", str(tmp_path / "r"), "--config", str(bad)]) == 2
    assert "--config" in capsys.readouterr().err
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("learning_rate = 0.1\n")
    assert main(["train", "--out", str(tmp_path / "r"), "--config", str(unknown)]) == 2
    assert "learning_rate" in capsys.readouterr().err
    assert main(["train", "--algo", "rainbow", "--out", str(tmp_path / "r")]) == 2
    assert "unknown algo 'rainbow'" in capsys.readouterr().err
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00\x01")
    assert main(["evaluate", "--policy", str(junk)]) == 2
    assert "not a readable econav checkpoint" in capsys.readouterr().err
    assert main(["evaluate", "--policy", "x.onnx"]) == 2


def test_evaluate_reports_the_metered_battery_energy_beside_ecem(capsys):
    from econav.policies import policy_path

    assert main(["evaluate", "--policy", str(policy_path("desert")), "--episodes", "1", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["success_rate"] == 1.0
    # 15 m at 0.66 m/s: 5 W of electronics for ~23 s and ~8 J/m of rolling on sand, at least
    assert 200.0 < result["battery_mean_j"] < 600.0 and result["energy_mean"] > 0
