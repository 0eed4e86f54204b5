"""``econav run`` refuses bad policies and foreign goals before touching the bus, and loads
nothing of the training stack."""

import subprocess
import sys
from pathlib import Path

from econav.cli import main

ROOT = Path(__file__).resolve().parents[1]


def test_a_bad_policy_is_refused(tmp_path, capsys):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"\x08\x07garbage")
    assert main(["run", "--policy", str(bad)]) == 2
    assert "refusing to drive" in capsys.readouterr().err


def test_another_goal_is_refused_for_a_route_policy(capsys):
    assert main(["run", "--policy", str(ROOT / "policies/desert.onnx"), "--goal", "0", "0"]) == 2
    err = capsys.readouterr().err
    assert "trained for the goal (7.0, 1.0)" in err and "omit --goal" in err


def test_run_loads_no_training_stack():
    code = """
import sys
from econav.cli import main
rc = main(["run", "--policy", "policies/desert.onnx", "--can-interface", "socketcand", "--can-port", "1",
           "--no-telemetry", "--max-cycles", "1"])
heavy = ("torch", "pybullet", "gymnasium", "onnx", "stable_baselines3")
loaded = sorted(m for m in heavy if m in sys.modules)
print("rc", rc, "loaded", ",".join(loaded))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert "rc 2 loaded \n" in out.stdout + "\n", (
        out.stdout + out.stderr
    )  # no bus there: exit 2, and nothing loaded
    assert "cannot open the CAN bus" in out.stderr


def test_a_trusted_key_refuses_an_unsigned_policy(tmp_path, capsys):
    key = tmp_path / "key.pem"
    assert main(["keygen", "--out", str(key)]) == 0
    capsys.readouterr()
    public = tmp_path / "key.pub.pem"
    args = ["run", "--policy", str(ROOT / "policies/desert.onnx"), "--trusted-key", str(public)]
    assert main([*args, "--no-telemetry", "--can-port", "1"]) == 2
    err = capsys.readouterr().err
    assert "refusing to drive" in err and "not signed" in err and "Traceback" not in err
