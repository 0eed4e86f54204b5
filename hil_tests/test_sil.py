"""Software-in-the-loop: every scenario in hil_tests/scenarios runs hub, sim and controller as
separate processes with the shipped policy and must meet its [expect] table (its wall-clock
timing checks are reported as warnings, not asserted: a shared CI machine is no benchmark);
two lockstep runs of one scenario put the same frames on the bus in the same order."""

import hashlib
import json
import warnings
from pathlib import Path

import pytest

from econav.sil import load_scenario, read_frames, run_scenario

SCENARIOS = sorted((Path(__file__).parent / "scenarios").glob("*.toml"))


KNOWN_FAILURES = {
    "rocky": "the shipped rocky policy was trained on the plant before rolling resistance; on the "
    "current plant it collides at 7.3 s (README, Battery energy); it needs retraining",
}
"""Scenarios that fail for a known, documented reason: strict, so a fix shows as XPASS."""


DRAWN = "nominal"
"""The one scenario whose path.png the suite draws (matplotlib takes a second or more a run)."""

RUNS: dict[str, tuple[Path, dict]] = {}
"""Run folders and summaries of the scenarios test_scenario drove in this session: the
determinism test compares its one run with the first (two lockstep drives fewer in CI)."""


@pytest.mark.parametrize(
    "path",
    [
        pytest.param(p, marks=pytest.mark.xfail(reason=KNOWN_FAILURES[p.stem], strict=True))
        if p.stem in KNOWN_FAILURES
        else p
        for p in SCENARIOS
    ],
    ids=[p.stem for p in SCENARIOS],
)
def test_scenario(path, tmp_path):
    scn = load_scenario(path)
    summary = run_scenario(scn, tmp_path, progress=None, draw=path.stem == DRAWN)
    RUNS[path.stem] = (tmp_path, summary)
    failed = [c for c in summary["checks"] if not c["ok"] and not c["timing"]]
    for c in summary["checks"]:
        if c["timing"] and not c["ok"]:  # a wall-clock figure: reported, not asserted (see above)
            warnings.warn(f"{path.stem}: {c['name']} missed on this machine: {c['detail']}", stacklevel=1)
    # a string, so that pytest prints it whole (a tuple's repr is cut to a line)
    context = ("outcome", "reason", "sim_time_s", "true_goal_distance_m", "path_length_m", "controller_stops",
               "controller_rejected_frames", "driver", "rogue_sent", "loop", "navigation")  # fmt: skip
    report = {"failed": failed, **{k: summary.get(k) for k in context}}
    assert not failed, json.dumps(report, indent=1, default=str)
    if scn.realtime:  # the figures were measured, whatever they are
        assert summary["loop"]["sync_to_command"]["p99_ms"] is not None and summary["loop"]["cycles"] > 500
    recorded = ("can.log", "truth.csv", "sim.json" if scn.faults.kill_controller_at else "controller.json")
    for name in recorded:
        assert (tmp_path / name).stat().st_size > 0, name
    assert (tmp_path / "path.png").exists() == (path.stem == DRAWN)
    if scn.faults.zenoh and not scn.faults.kill_controller_at:
        assert (tmp_path / "telemetry.mcap").stat().st_size > 0 and summary["telemetry_samples"] > 100
    assert summary["interrupted"] is False
    nav = summary["navigation"]
    if nav is not None and nav["plans"]:  # the navigator's counters reach the summary
        assert nav["recoveries"] >= 0 and nav["guarded"] >= 0, nav
    if not scn.faults.kill_controller_at:  # the controller's battery ledger and the plant's meter
        battery = summary["battery"]
        assert battery["ledger_j"] > 0 and battery["metered_j"] > 0 and battery["span_s"] > 0


def traffic(log: Path) -> list[str]:
    """The frames of a python-can .log without host timestamps, through the controller's last command."""
    frames = [f"{fid:03X}#{data.hex().upper()}" for fid, data in read_frames(log)]
    last = max(i for i, f in enumerate(frames) if f.startswith("100#"))
    return frames[: last + 1]


@pytest.mark.parametrize("name", ["nominal", "goal_obstacle"])  # a route policy; planning and a replan
def test_two_lockstep_runs_put_identical_traffic_on_the_bus(tmp_path, name):
    scn = load_scenario(SCENARIOS[[p.stem for p in SCENARIOS].index(name)])
    runs = []
    for run in ("a", "b"):
        if run == "a" and name in RUNS:  # test_scenario drove it in this session
            folder, summary = RUNS[name]
        else:
            folder, summary = tmp_path / run, run_scenario(scn, tmp_path / run, progress=None, draw=False)
        frames = traffic(folder / "can.log")
        keep = ("outcome", "reason", "energy_estimated_u")
        decided = {**{k: summary[k] for k in keep}, "battery_ledger_j": summary["battery"]["ledger_j"]}
        runs.append((hashlib.sha256("\n".join(frames).encode()).hexdigest(), len(frames),
                     decided, summary["driver"], summary))  # fmt: skip
    assert runs[0][1] > 1000
    assert runs[0][:4] == runs[1][:4]  # the bus traffic and everything the controller decided
    # The sim's own record (truth.csv) runs on for as long as the teardown takes after the
    # controller's last command, with the rover stopped: a CI run saw 23.14 against 23.16 s and
    # 0.2 mm more path. Equal up to that tail:
    a, b = runs[0][4], runs[1][4]
    assert abs(a["sim_time_s"] - b["sim_time_s"]) <= 0.1
    assert a["path_length_m"] == pytest.approx(b["path_length_m"], abs=1e-3)
    assert a["energy_true_u"] == pytest.approx(b["energy_true_u"], abs=1e-3)
    assert a["battery"]["metered_j"] == pytest.approx(b["battery"]["metered_j"], abs=1e-3)  # the same span


def test_a_first_goal_the_controller_refuses_ends_the_run_with_its_reason(tmp_path, capsys):
    # a goal 0.1 m from the map's edge, on the command line: `econav run` refuses it at start
    from econav.cli import main

    (tmp_path / "s.toml").write_text(
        'world = "desert"\nworld_seed = 5002\nstart = [-0.3, 0.4]\ngoal = [9.9, -5.1]\nmax_seconds = 10.0\n'
    )
    assert main(["sil", str(tmp_path / "s.toml"), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.count("\n") == 1, err
    assert "the controller exited before it was ready" in err and "too near the map's edge" in err, err
