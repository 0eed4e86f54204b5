"""``econav run`` refuses bad policies and foreign goals before touching the bus, and loads
nothing of the training stack."""

import subprocess
import sys
from pathlib import Path

import pytest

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


def _goal_policy(tmp_path):
    """A goal-conditioned policy file (an untrained network: only its metadata matters here)."""
    from econav.controller.policy.schema import current_metadata
    from econav.controller.route import GOAL_OBS_SIZE
    from econav.controller.state import DEFAULT_SPEC
    from econav.export.onnx_export import attach_metadata, to_onnx_bytes, write_policy
    from econav.training.agent import DQNConfig, build

    net, _ = build(DQNConfig(algo="dqn", hidden=16), GOAL_OBS_SIZE)
    meta = current_metadata(None, DEFAULT_SPEC, {"config": {"agent": {"algo": "dqn"}}, "steps": 0}, "0")
    return write_policy(attach_metadata(to_onnx_bytes(net, GOAL_OBS_SIZE), meta), tmp_path / "goal.onnx").path


def test_a_goal_conditioned_policy_needs_a_good_map_and_a_goal_on_it(tmp_path, capsys):
    from econav.controller.map_file import SurveyMap, save_map

    policy = str(_goal_policy(tmp_path))
    assert main(["run", "--policy", policy, "--no-telemetry"]) == 2
    assert "--map: a goal-conditioned policy plans its routes on a terrain map" in capsys.readouterr().err
    (tmp_path / "bad.npz").write_text("no map")
    assert main(["run", "--policy", policy, "--map", str(tmp_path / "bad.npz"), "--no-telemetry"]) == 2
    assert "--map: " in (err := capsys.readouterr().err) and "not an .npz map" in err
    import numpy as np

    save_map(tmp_path / "m.npz", SurveyMap(np.zeros((11, 11)), np.zeros((11, 11), bool), 0.0, 0.0, 0.1, 0.05))
    args = ["run", "--policy", policy, "--map", str(tmp_path / "m.npz"), "--no-telemetry", "--can-port", "1"]
    assert main([*args, "--goal", "5", "5"]) == 2
    assert (
        "--goal 5 5: the goal (5.0, 5.0) lies outside the map (x 0..1 m, y 0..1 m)" in capsys.readouterr().err
    )


def test_a_route_policy_takes_no_map(tmp_path, capsys):
    args = ["run", "--policy", str(ROOT / "policies/desert.onnx"), "--map", str(tmp_path / "m.npz")]
    assert main(args) == 2
    assert "only a goal-conditioned policy plans on a map" in capsys.readouterr().err


def test_a_route_policy_has_no_routes_to_wait_for(capsys):
    args = ["run", "--policy", str(ROOT / "policies/desert.onnx"), "--plan-wait", "--no-telemetry"]
    assert main([*args, "--can-port", "1"]) == 2
    assert "--plan-wait: this policy drives the one route of the desert world" in capsys.readouterr().err


def test_plan_wait_is_for_lockstep_on_sync_not_for_a_timer(tmp_path, capsys):
    from econav.controller.map_file import save_map
    from econav.firmware_sim.maps import survey
    from econav.firmware_sim.worldgen import make_world

    save_map(tmp_path / "m.npz", survey(make_world("desert", 5002)))
    args = ["run", "--policy", str(ROOT / "policies/goal.onnx"), "--map", str(tmp_path / "m.npz")]
    assert main([*args, "--plan-wait", "--mode", "timer", "--no-telemetry", "--can-port", "1"]) == 2
    assert "--plan-wait holds the cycle" in capsys.readouterr().err


@pytest.mark.parametrize("value", ["-1", "nan", "inf", "0.5"])
def test_a_bad_give_up_time_is_refused(capsys, value):
    args = ["run", "--policy", str(ROOT / "policies/desert.onnx"), "--give-up-after", value, "--no-telemetry"]
    assert main([*args, "--can-port", "1"]) == 2
    err = capsys.readouterr().err
    assert f"--give-up-after must be 0 (never) or a finite number of seconds >= 1, got {float(value)}" in err


def test_a_goal_conditioned_policy_does_not_give_up_on_progress(capsys):
    args = ["run", "--policy", str(ROOT / "policies/goal.onnx"), "--give-up-after", "20", "--no-telemetry"]
    assert main([*args, "--can-port", "1"]) == 2
    assert "--give-up-after: a goal-conditioned policy follows a planned route" in capsys.readouterr().err


def test_a_fixed_goal_policy_is_driven_greedily(capsys):
    args = ["run", "--policy", str(ROOT / "policies/desert.onnx"), "--hold-margin", "0.2", "--no-telemetry"]
    assert main([*args, "--can-port", "1"]) == 2
    assert (
        "--hold-margin: this policy drives the one route of the desert world, greedily"
        in capsys.readouterr().err
    )
    assert main(["evaluate", "--policy", str(ROOT / "policies/desert.onnx"), "--hold-margin", "0.2"]) == 2
    assert "--hold-margin: a fixed-goal policy is driven greedily" in capsys.readouterr().err


@pytest.mark.parametrize("value", ["-0.1", "nan"])
def test_a_bad_hold_margin_is_refused(tmp_path, capsys, value):
    args = ["run", "--policy", str(ROOT / "policies/goal.onnx"), "--map", str(tmp_path / "m.npz")]
    assert main([*args, "--hold-margin", value, "--no-telemetry", "--can-port", "1"]) == 2
    assert f"--hold-margin must be a finite number >= 0, got {float(value)}" in capsys.readouterr().err
    assert main(["evaluate", "--policy", str(ROOT / "policies/goal.onnx"), "--hold-margin", value]) == 2
    assert "--hold-margin" in capsys.readouterr().err
