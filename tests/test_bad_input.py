"""Every bad input a user can give the CLI exits 2 with one line that names the field (or the flag
or the file) and the problem: no traceback, nothing run. Also: the schema checks of
:func:`econav.tomlfile.from_table` on each kind of annotation, and every shipped scenario and
config still loads."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest

from econav.cli import main
from econav.errors import ConfigError
from econav.tomlfile import check_range, from_table

BINARY = bytes(range(256))


@dataclass(frozen=True)
class Case:
    """One bad input: argv ({d} = the test's folder), the files it names, what stderr must say."""

    argv: list[str]
    says: str
    files: dict[str, str | bytes] = field(default_factory=dict)


def scn(text: str, says: str, world: bool = True) -> Case:
    """`econav sil` on a scenario file s.toml holding ``text`` (after world = "desert")."""
    body = ('world = "desert"\n' if world else "") + text
    return Case(["sil", "{d}/s.toml"], says, {"s.toml": body})


def faults(text: str, says: str) -> Case:
    return scn(f"[faults]\n{text}\n", f"s.toml [faults] {says}")


def expect(text: str, says: str) -> Case:
    return scn(f"[expect]\n{text}\n", f"s.toml [expect] {says}")


def train_cfg(text: str, says: str) -> Case:
    return Case(["train", "--out", "{d}/run", "--config", "{d}/c.toml"], says, {"c.toml": text})


def exp(
    text: str, says: str, head: str = 'algos = ["dqn"]\nworlds = ["desert"]\nseeds = [0]\nsteps = 10\n'
) -> Case:
    return Case(["experiments", "{d}/e.toml", "--results", "{d}/results"], says, {"e.toml": head + text})


def path_csv(text: str | bytes, says: str, *flags: str) -> Case:
    return Case(["energy", "{d}/p.csv", *flags], says, {"p.csv": text})


HUGE = str(2**70)
SCENARIO_CASES = [
    # the [faults] table
    faults("drop = 2.0", "drop: must be a number in [0, 1], got 2.0"),
    faults("drop = -0.1", "drop: must be a number in [0, 1], got -0.1"),
    faults('drop = "high"', "drop: must be a number, got 'high'"),
    faults("drop = true", "drop: must be a number, got true"),
    faults("corrupt = 1.5", "corrupt: must be a number in [0, 1], got 1.5"),
    faults("corrupt = nan", "corrupt: must be a finite number, got nan"),
    faults("delay_ms = -1", "delay_ms: must be a number >= 0, got -1.0"),
    faults("delay_ms = inf", "delay_ms: must be a finite number, got inf"),
    faults("delay_bursts = [4.0]", "delay_bursts: must be a list of 2 numbers, got [4.0]"),
    faults("delay_bursts = [0.0, 0.5]", "delay_bursts[0]: must be a number > 0, got 0.0"),
    faults("delay_bursts = [1.0, 2.0]", "delay_bursts[1]: must be a number in [0, 1], got 2.0"),
    faults("gps_outage = [5.0]", "gps_outage: must be a list of 2 numbers, got [5.0]"),
    faults("gps_outage = [5.0, 10.0, 15.0]", "gps_outage: must be a list of 2 numbers"),
    faults("gps_outage = [15.0, 5.0]", "gps_outage: must be [t0, t1] with t0 < t1, got [15.0, 5.0]"),
    faults("gps_outage = [-1.0, 5.0]", "gps_outage[0]: must be a number >= 0, got -1.0"),
    faults('gps_outage = "5-15"', "gps_outage: must be a list of 2 numbers, got '5-15'"),
    faults('gps_outage = [5.0, "x"]', "gps_outage: must be a list of 2 numbers"),
    faults("gps_outage = [5.0, inf]", "gps_outage: must be a list of 2 numbers, got [5.0, inf]"),
    faults("driver_outage = [7.0, 7.0]", "driver_outage: must be [t0, t1] with t0 < t1"),
    faults("compass_noise_scale = -3", "compass_noise_scale: must be a number >= 0, got -3.0"),
    faults("rogue = 1", "rogue: must be true or false, got 1"),
    faults('rogue = "yes"', "rogue: must be true or false, got 'yes'"),
    faults("kill_controller_at = -1", "kill_controller_at: must be a number >= 0, got -1.0"),
    faults("kill_controller_at = nan", "kill_controller_at: must be a finite number, got nan"),
    faults('zenoh = "off"', "zenoh: must be true or false, got 'off'"),
    scn("[faults]\nloss = 0.1\n", "s.toml [faults]: unknown settings: loss"),
    scn("faults = 3\n", "s.toml faults: must be a table, got 3"),
    scn("faults = [1, 2]\n", "s.toml faults: must be a table, got [1, 2]"),
    # the [expect] table
    expect('outcome = "teleport"', "outcome: must be one of 'starting', 'driving', 'stopped', 'goal'"),
    expect('outcome = ["goal", "teleport"]', "outcome: must be one of"),
    expect("outcome = []", "outcome: must name at least one outcome, got []"),
    expect("outcome = 3", "outcome: must be a string or a list of strings, got 3"),
    expect('outcome = ["goal", 3]', "outcome: must be a string or a list of strings"),
    expect("min_rejected = { foo = 3 }", "min_rejected: must be one of 'crc', 'counter', 'mac'"),
    expect("min_rejected = { accepted = 3 }", "min_rejected: must be one of"),
    expect("min_rejected = { mac = -1 }", "min_rejected.mac: must be an integer >= 0, got -1"),
    expect("min_rejected = { mac = 1.5 }", "min_rejected: must be a table of integers, got {'mac': 1.5}"),
    expect("min_rejected = { mac = true }", "min_rejected: must be a table of integers"),
    expect("min_rejected = 50", "min_rejected: must be a table of integers, got 50"),
    expect("max_wheel_speed = -1", "max_wheel_speed: must be a number >= 0, got -1.0"),
    expect("max_commanded_speed = nan", "max_commanded_speed: must be a finite number, got nan"),
    expect("max_energy_ratio = 0", "max_energy_ratio: must be a number > 0, got 0.0"),
    expect("stop_within_s = -0.5", "stop_within_s: must be a number >= 0, got -0.5"),
    expect("watchdog_within_s = inf", "watchdog_within_s: must be a finite number, got inf"),
    expect("max_overruns = -1", "max_overruns: must be an integer >= 0, got -1"),
    expect("max_overruns = 1.5", "max_overruns: must be an integer, got 1.5"),
    expect('max_command_latency_p99_ms = "fast"', "max_command_latency_p99_ms: must be a number, got 'fast'"),
    expect('stops = "motor driver heartbeat lost"', "stops: must be a list of strings"),
    expect('stops = [""]', "stops: must be the stop reasons the controller reports"),
    expect("stops = [1]", "stops: must be a list of strings, got [1]"),
    scn("[expect]\nspeed = 1\n", "s.toml [expect]: unknown settings: speed"),
    scn('expect = "goal"\n', "s.toml expect: must be a table, got 'goal'"),
    # top-level settings and the file itself
    scn("", "s.toml: an empty scenario: it names no world", world=False),
    scn("# nothing but a comment\n", "s.toml: an empty scenario", world=False),
    scn("[faults]\ndrop = 0.1\n", "s.toml world: missing", world=False),
    scn(
        'world = "moon"\n',
        "s.toml world: must be one of 'desert', 'forest', 'rocky', 'hills', got 'moon'",
        world=False,
    ),
    scn("world = 3\n", "s.toml world: must be a string, got 3", world=False),
    scn("world_seed = -1\n", "s.toml world_seed: must be an integer in [0, 2**32), got -1"),
    scn("world_seed = 4294967296\n", "s.toml world_seed: must be an integer in [0, 2**32), got 4294967296"),
    scn("world_seed = 1.5\n", "s.toml world_seed: must be an integer, got 1.5"),
    scn("noise_seed = -5\n", "s.toml noise_seed: must be an integer in [0, 2**32), got -5"),
    scn("max_seconds = nan\n", "s.toml max_seconds: must be a finite number, got nan"),
    scn("max_seconds = -5\n", "s.toml max_seconds: must be a number > 0, got -5.0"),
    scn("max_seconds = 0\n", "s.toml max_seconds: must be a number > 0, got 0.0"),
    scn("max_seconds = inf\n", "s.toml max_seconds: must be a finite number, got inf"),
    scn('max_seconds = "long"\n', "s.toml max_seconds: must be a number, got 'long'"),
    scn("lockstep_timeout_s = 0\n", "s.toml lockstep_timeout_s: must be a number > 0, got 0.0"),
    scn('realtime = "yes"\n', "s.toml realtime: must be true or false, got 'yes'"),
    scn('name = ""\n', "s.toml name: must be a plain name"),
    scn('name = "a/b"\n', "s.toml name: must be a plain name"),
    scn("name = 3\n", "s.toml name: must be a string, got 3"),
    scn("policy = 3\n", "s.toml policy: must be a string, got 3"),
    scn('policy = "{d}/nope.onnx"\n', "policy: no policy file"),
    scn('policy = "{d}"\n', "policy: no policy file"),
    scn("speed = 3\n", "s.toml: unknown settings: speed"),
    Case(["sil", "{d}/s.toml"], "s.toml: not a text file", {"s.toml": BINARY}),
    Case(["sil", "{d}/s.toml"], "s.toml: not TOML", {"s.toml": "world = \n"}),
    Case(
        ["sil", "{d}/s.toml"],
        "s.toml: not TOML: arrays or tables nested too deep",
        {"s.toml": "a = " + "[" * 5000},
    ),
    Case(["sil", "{d}/nope.toml"], "nope.toml: No such file"),
    Case(["sil", "{d}"], "Is a directory"),
]

TRAIN_CASES = [
    Case(["train", "--out", "{d}/run", "--seed", "-1"], "--seed: must be an integer in [0, 2**32), got -1"),
    Case(
        ["train", "--out", "{d}/run", "--seed", HUGE], f"--seed: must be an integer in [0, 2**32), got {HUGE}"
    ),
    Case(
        ["train", "--out", "{d}/run", "--steps", "0"], "--steps: must be an integer in [1, 1000000000], got 0"
    ),
    Case(
        ["train", "--out", "{d}/run", "--steps", "-3"],
        "--steps: must be an integer in [1, 1000000000], got -3",
    ),
    Case(["train", "--out", "{d}/run", "--steps", HUGE], "--steps: must be an integer in [1, 1000000000]"),
    Case(["train", "--out", "{d}/run", "--algo", "rainbow"], "--algo: unknown algo 'rainbow'"),
    train_cfg('lr = "fast"\n', "c.toml lr: must be a number, got 'fast'"),
    train_cfg("lr = 0\n", "c.toml lr: must be a number in (0, 1], got 0.0"),
    train_cfg("lr = nan\n", "c.toml lr: must be a finite number, got nan"),
    train_cfg("lr = -1e-3\n", "c.toml lr: must be a number in (0, 1], got -0.001"),
    train_cfg("gamma = 1.5\n", "c.toml gamma: must be a number in (0, 1], got 1.5"),
    train_cfg("gamma = 0\n", "c.toml gamma: must be a number in (0, 1], got 0.0"),
    train_cfg("seed = -1\n", "c.toml seed: must be an integer in [0, 2**32), got -1"),
    train_cfg("world_seed = 4294967296\n", "c.toml world_seed: must be an integer in [0, 2**32)"),
    train_cfg("total_steps = 0\n", "c.toml total_steps: must be an integer in [1, 1000000000], got 0"),
    train_cfg("batch_size = 0\n", "c.toml batch_size: must be an integer >= 1, got 0"),
    train_cfg("buffer_size = 1000000000000\n", "c.toml buffer_size: must be an integer in [1, 10000000]"),
    train_cfg("n_step = 1.5\n", "c.toml n_step: must be an integer, got 1.5"),
    train_cfg("n_step = true\n", "c.toml n_step: must be an integer, got true"),
    train_cfg("eps_start = 2\n", "c.toml eps_start: must be a number in [0, 1], got 2.0"),
    train_cfg("per_beta0 = -1\n", "c.toml per_beta0: must be a number in [0, 1], got -1.0"),
    train_cfg("hidden = 0\n", "c.toml hidden: must be an integer in [1, 4096], got 0"),
    train_cfg("heads = 3\n", "c.toml d_attn: must be a multiple of heads (3), got 32"),
    train_cfg("eval_every = -1\n", "c.toml eval_every: must be an integer >= 0, got -1"),
    train_cfg(
        "eval_every = 100\nworld_seed = 3\n", "c.toml eval_every: evaluates on the kind's default world"
    ),
    train_cfg("reward_scale = 0\n", "c.toml reward_scale: must be a number > 0, got 0.0"),
    train_cfg("max_grad_norm = inf\n", "c.toml max_grad_norm: must be a finite number, got inf"),
    train_cfg("learning_starts = -1\n", "c.toml learning_starts: must be an integer >= 0, got -1"),
    train_cfg(
        'world = "moon"\n', "c.toml world: must be one of 'desert', 'forest', 'rocky', 'hills', got 'moon'"
    ),
    train_cfg("[env]\ngoal_radius = 0\n", "c.toml [env] goal_radius: must be a number > 0, got 0.0"),
    train_cfg("[env]\nt_max = 0\n", "c.toml [env] t_max: must be an integer >= 1, got 0"),
    train_cfg("[env]\nt_max = 60.5\n", "c.toml [env] t_max: must be an integer, got 60.5"),
    train_cfg(
        "[env]\nrandom_start_prob = 1.5\n", "c.toml [env] random_start_prob: must be a number in [0, 1]"
    ),
    train_cfg(
        "[env]\nrandom_start_prob = 0.6\nroute_start_prob = 0.6\n",
        "c.toml [env] random_start_prob: random_start_prob + route_start_prob must be <= 1",
    ),
    train_cfg('[env]\nroute_start_route = "scenic"\n', "c.toml [env] route_start_route: must be one of"),
    train_cfg("[env]\nbogus = 1\n", "c.toml [env]: unknown settings: bogus"),
    train_cfg("env = 3\n", "c.toml [env]: must be a table, got 3"),
    train_cfg('[reward]\npath_penalty = "x"\n', "c.toml [reward] path_penalty: must be one of 'per_step'"),
    train_cfg("[reward]\nlambda_e = -1\n", "c.toml [reward] lambda_e: must be a number >= 0, got -1.0"),
    train_cfg("[reward]\nshaping_gamma = 2\n", "c.toml [reward] shaping_gamma: must be a number in (0, 1]"),
    train_cfg("[reward]\nenergy_ref = 0\n", "c.toml [reward] energy_ref: must be a number > 0, got 0.0"),
    train_cfg("[reward]\ngoal = nan\n", "c.toml [reward] goal: must be a finite number, got nan"),
    train_cfg(
        "[reward]\nprogress_potential = 3\n", "c.toml [reward] progress_potential: must be a string, got 3"
    ),
    train_cfg(
        '[env]\nroute_start_prob = 0.5\nroute_start_route = "shaping"\n',
        'c.toml env: route_start_route "shaping" needs reward progress_potential "oracle"',
    ),
    train_cfg("learning_rate = 0.1\n", "c.toml: unknown settings: learning_rate"),
    Case(
        ["train", "--out", "{d}/run", "--config", "{d}/c.toml"], "c.toml: not a text file", {"c.toml": BINARY}
    ),
    Case(["train", "--out", "{d}/run", "--config", "{d}"], "Is a directory"),
    Case(["train", "--out", "{d}/run", "--config", "{d}/nope.toml"], "nope.toml: No such file"),
]

COMMAND_CASES = [
    # evaluate
    Case(
        ["evaluate", "--policy", "policies/desert.onnx", "--episodes", "0"],
        "--episodes: must be an integer in [1, 1000000], got 0",
    ),
    Case(
        ["evaluate", "--policy", "policies/desert.onnx", "--episodes", "-5"],
        "--episodes: must be an integer in [1, 1000000]",
    ),
    Case(
        ["evaluate", "--policy", "policies/desert.onnx", "--episodes", HUGE],
        "--episodes: must be an integer in [1, 1000000]",
    ),
    Case(
        ["evaluate", "--policy", "policies/desert.onnx", "--seed", "-1"],
        "--seed: must be an integer in [0, 2**32), got -1",
    ),
    Case(
        ["evaluate", "--policy", "policies/desert.onnx", "--seed", HUGE],
        "--seed: must be an integer in [0, 2**32)",
    ),
    Case(["evaluate", "--policy", "{d}/nope.pt"], "nope.pt: no such checkpoint"),
    Case(["evaluate", "--policy", "{d}"], "not a readable econav checkpoint"),
    Case(
        ["evaluate", "--policy", "{d}/junk.pt"],
        "junk.pt: not a readable econav checkpoint",
        {"junk.pt": BINARY},
    ),
    # terrain and oracle
    Case(
        ["terrain", "--world", "desert", "--seed", "-3"], "--seed: must be an integer in [0, 2**32), got -3"
    ),
    Case(
        ["terrain", "--world", "desert", "--seed", HUGE],
        f"--seed: must be an integer in [0, 2**32), got {HUGE}",
    ),
    Case(["oracle", "--world", "desert", "--seed", "-1"], "--seed: must be an integer in [0, 2**32), got -1"),
    Case(["oracle", "--world", "desert", "--seed", str(2**32)], "--seed: must be an integer in [0, 2**32)"),
    Case(
        ["terrain", "--world", "desert", "--png", "out.txt"], "--png out.txt: the file name must end in .png"
    ),
    # energy
    path_csv(
        "x,y,z\n0,0,0\n1e308,1e308,1e308\n",
        "p.csv: segment 0 (points 1 to 2): its length or energy overflows",
    ),
    path_csv("x,y,z\n0,0,0\n1e308,1e308,1e308\n", "overflows a float", "--json"),
    path_csv("x,y,z\n0,0,0\n1e300,0,1e300\n", "overflows a float", "--eta-us", "1e10"),
    path_csv("x,y,z\n0,0,0,0\n1,1,1\n", "p.csv: line 2: expected 3 columns, found 4"),
    path_csv("x,y,z\n0,0,0\n1,1\n", "p.csv: line 3: expected 3 columns, found 2"),
    path_csv("x,y,z\n0,0,0\n1,1,1,\n", "p.csv: line 3: expected 3 columns, found 4"),
    path_csv("x,y,z\n0,0,0\n1,nan,1\n", "p.csv: line 3: column y is not finite: 'nan'"),
    path_csv("x,y,z\n0,0,0\n1,1,inf\n", "p.csv: line 3: column z is not finite: 'inf'"),
    path_csv("x,y,z\n0,0,0\n1e999,1,1\n", "p.csv: line 3: column x is not finite: '1e999'"),
    path_csv("x,y,z\n0,0,0\n1,1,1\n", "--eta-us must be a finite number >= 0, got nan", "--eta-us", "nan"),
    path_csv("x,y,z\n0,0,0\n1,1,1\n", "--eta-ds must be a finite number >= 0, got inf", "--eta-ds", "inf"),
    path_csv(
        "x,y,z\n0,0,0\n1,1,1\n", "--base-per-m must be a finite number >= 0, got -1", "--base-per-m", "-1"
    ),
    path_csv(BINARY, "p.csv: cannot read"),
    path_csv("", "p.csv: empty file"),
    path_csv("x,y\n0,0\n1,1\n", "p.csv: line 1: header lacks column(s) z"),
    Case(["energy", "{d}"], "cannot read"),
    Case(["energy", "{d}/nope.csv"], "nope.csv: cannot read"),
    # validate
    Case(
        ["validate", "policies/desert.onnx", "--states", "0"],
        "--states: must be an integer in [1, 1000000], got 0",
    ),
    Case(
        ["validate", "policies/desert.onnx", "--states", HUGE], "--states: must be an integer in [1, 1000000]"
    ),
    Case(
        ["validate", "policies/desert.onnx", "--episodes", "-1"],
        "--episodes: must be an integer in [0, 10000], got -1",
    ),
    Case(
        ["validate", "policies/desert.onnx", "--seed", "-1"],
        "--seed: must be an integer in [0, 2**32), got -1",
    ),
    Case(["validate", "{d}/nope.onnx"], "POLICY.onnx {d}/nope.onnx: no such file"),
    Case(["validate", "{d}"], "POLICY.onnx {d}: a directory"),
    Case(
        ["validate", "policies/desert.onnx", "--checkpoint", "{d}/nope.pt"],
        "--checkpoint {d}/nope.pt: no such file",
    ),
    # telemetry
    Case(["telemetry", "--every", "0"], "--every: must be a number in (0, 3600], got 0.0"),
    Case(["telemetry", "--every", "nan"], "--every: must be a finite number in (0, 3600], got nan"),
    Case(["telemetry", "--every", "-1"], "--every: must be a number in (0, 3600], got -1.0"),
    Case(["telemetry", "--every", "1e300"], "--every: must be a number in (0, 3600], got 1e+300"),
    Case(["telemetry", "--seconds", "-1"], "--seconds: must be a number > 0, got -1.0"),
    Case(["telemetry", "--seconds", "inf"], "--seconds: must be a finite number > 0, got inf"),
    # demo
    Case(["demo", "--max-seconds", "inf"], "--max-seconds: must be a finite number > 0, got inf"),
    Case(["demo", "--max-seconds", "-1"], "--max-seconds: must be a number > 0, got -1.0"),
    Case(["demo", "--max-seconds", "nan"], "--max-seconds: must be a finite number > 0, got nan"),
    Case(["demo", "--policy", "{d}/nope.onnx"], "no policy {d}/nope.onnx"),
    Case(["demo", "--policy", "{d}"], "no policy {d}"),
]

EXPERIMENT_CASES = [
    Case(["experiments", "{d}/e.toml"], "e.toml: not a text file", {"e.toml": BINARY}),
    Case(["experiments", "{d}"], "Is a directory"),
    Case(
        ["experiments", "configs/experiments/smoke.toml", "--jobs", "0"],
        "--jobs: must be an integer in [1, 256], got 0",
    ),
    Case(
        ["experiments", "configs/experiments/smoke.toml", "--jobs", HUGE],
        "--jobs: must be an integer in [1, 256]",
    ),
    exp(
        'algos = "dqn"\nworlds = ["desert"]\nseeds = [0]\nsteps = 10\n',
        "e.toml algos: must be a list of strings, got 'dqn'",
        head="",
    ),
    exp(
        'algos = ["rainbow"]\nworlds = ["desert"]\nseeds = [0]\nsteps = 10\n',
        "e.toml algos: unknown algos ['rainbow']",
        head="",
    ),
    exp(
        'algos = []\nworlds = ["desert"]\nseeds = [0]\nsteps = 10\n',
        "e.toml algos: must name at least one",
        head="",
    ),
    exp(
        'algos = ["dqn", "dqn"]\nworlds = ["desert"]\nseeds = [0]\nsteps = 10\n',
        "e.toml algos: each at most once",
        head="",
    ),
    exp(
        'algos = ["dqn"]\nworlds = ["moon"]\nseeds = [0]\nsteps = 10\n',
        "e.toml worlds: unknown worlds ['moon']",
        head="",
    ),
    exp(
        'algos = ["dqn"]\nworlds = ["desert"]\nseeds = [-1]\nsteps = 10\n',
        "e.toml seeds: must be an integer in [0, 2**32), got -1",
        head="",
    ),
    exp(
        'algos = ["dqn"]\nworlds = ["desert"]\nseeds = [0, 0]\nsteps = 10\n',
        "e.toml seeds: each at most once",
        head="",
    ),
    exp(
        'algos = ["dqn"]\nworlds = ["desert"]\nseeds = [1.5]\nsteps = 10\n',
        "e.toml seeds: must be a list of integers",
        head="",
    ),
    exp(
        'algos = ["dqn"]\nworlds = ["desert"]\nseeds = []\nsteps = 10\n',
        "e.toml seeds: must name at least one",
        head="",
    ),
    exp(
        'algos = ["dqn"]\nworlds = ["desert"]\nseeds = [0]\nsteps = 0\n',
        "e.toml steps: must be an integer in [1, 1000000000], got 0",
        head="",
    ),
    exp(
        'algos = ["dqn"]\nworlds = ["desert"]\nseeds = [0]\nsteps = "many"\n',
        "e.toml steps: must be an integer, got 'many'",
        head="",
    ),
    exp(
        'algos = ["dqn"]\nworlds = ["desert"]\nseeds = [0]\nsteps = 10.0\n',
        "e.toml steps: must be an integer, got 10.0",
        head="",
    ),
    exp('algos = ["dqn"]\nworlds = ["desert"]\nseeds = [0]\n', "e.toml: missing settings: steps", head=""),
    exp("eval_episodes = 0\n", "e.toml eval_episodes: must be an integer >= 1, got 0"),
    exp('name = "../x"\n', "e.toml name: must be a plain folder name"),
    exp("name = 3\n", "e.toml name: must be a string, got 3"),
    exp("speed = 3\n", "e.toml: unknown settings: speed"),
    exp("config = 3\n", "e.toml config: must be a table ([config]), got 3"),
    exp('[config]\nlr = "fast"\n', "e.toml [config] lr: must be a number, got 'fast'"),
    exp("[config]\nbogus = 1\n", "e.toml [config]: unknown settings: bogus"),
    exp("[config]\nseed = 3\n", "e.toml [config] seed: set by the grid"),
    exp(
        "[config.env]\ngoal_radius = -1\n", "e.toml [config.env] goal_radius: must be a number > 0, got -1.0"
    ),
    exp('[config]\nworld = "forest"\n', "e.toml [config] world: must hold per-world tables"),
    exp("[config.world.moon]\nlr = 0.1\n", "e.toml [config.world]: unknown worlds ['moon']"),
    exp("[config.world.desert]\nlr = -1\n", "config.world.desert] lr: must be a number in (0, 1], got -1.0"),
    exp('[config]\nfile = "{d}/nope.toml"\n', "config file {d}/nope.toml: No such file"),
    exp("[config]\nfile = 3\n", "e.toml [config] file: must be a string (a TOML file), got 3"),
    exp('[config]\nfile = "{d}/c.toml"\n', "(with {d}/c.toml) lr: must be a number in (0, 1]"),
]
EXPERIMENT_CASES[-1].files["c.toml"] = "lr = 5.0\n"

CASES = SCENARIO_CASES + TRAIN_CASES + COMMAND_CASES + EXPERIMENT_CASES


@pytest.fixture(autouse=True)
def nothing_runs(monkeypatch):
    """A refused input starts no drive, training, evaluation, validation or telemetry session."""

    def refuse(*args, **kwargs):
        raise AssertionError("a bad input got past the checks")

    import econav.controller.telemetry
    import econav.export.validate
    import econav.sil
    import econav.training.dqn
    import econav.training.evaluate
    import econav.training.experiments

    for module, name in (
        (econav.sil, "run_scenario"),
        (econav.training.dqn, "train"),
        (econav.training.evaluate, "evaluate"),
        (econav.export.validate, "validate"),
        (econav.controller.telemetry, "subscribe"),
        (econav.training.experiments, "run_experiment"),
        (econav.training.experiments, "report"),
    ):
        monkeypatch.setattr(module, name, refuse)


@pytest.mark.parametrize("case", CASES, ids=[f"{c.argv[0]}-{i}" for i, c in enumerate(CASES)])
def test_bad_input_exits_2_with_one_line_naming_the_problem(case, tmp_path, capsys):
    d = str(tmp_path)
    for name, content in case.files.items():
        if isinstance(content, bytes):
            (tmp_path / name).write_bytes(content)
        else:
            (tmp_path / name).write_text(content.replace("{d}", d))
    assert main([a.replace("{d}", d) for a in case.argv]) == 2
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    assert captured.err.count("\n") == 1, captured.err  # one line
    assert captured.err.startswith(f"econav {case.argv[0]}: error: "), captured.err
    assert case.says.replace("{d}", d) in captured.err, captured.err
    assert captured.out == ""


def test_there_are_many_cases():
    assert len(CASES) >= 155


# from_table on each kind of annotation


@dataclass(frozen=True)
class Inner:
    level: int = 0

    def __post_init__(self) -> None:
        check_range(self.level, "level", 0, 9)


@dataclass(frozen=True)
class Kinds:
    flag: bool = False
    count: int = 0
    ratio: float = 0.0
    label: str = ""
    maybe: float | None = None
    pair: tuple[float, float] | None = None
    names: list[str] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    mode: Literal["a", "b"] = "a"
    inner: Inner = field(default_factory=Inner)


@pytest.mark.parametrize(
    ("table", "says"),
    [
        ({"flag": 1}, "k.toml flag: must be true or false, got 1"),
        ({"count": True}, "k.toml count: must be an integer, got true"),
        ({"count": 2.0}, "k.toml count: must be an integer, got 2.0"),
        ({"ratio": False}, "k.toml ratio: must be a number, got false"),
        ({"ratio": float("nan")}, "k.toml ratio: must be a finite number, got nan"),
        ({"ratio": 10**400}, "k.toml ratio: must be a finite number"),
        ({"label": 3}, "k.toml label: must be a string, got 3"),
        ({"maybe": "x"}, "k.toml maybe: must be a number, got 'x'"),
        ({"maybe": float("-inf")}, "k.toml maybe: must be a finite number, got -inf"),
        ({"pair": [1.0]}, "k.toml pair: must be a list of 2 numbers, got [1.0]"),
        ({"pair": [1.0, "2"]}, "k.toml pair: must be a list of 2 numbers"),
        ({"names": ["a", 1]}, "k.toml names: must be a list of strings, got ['a', 1]"),
        ({"names": "a"}, "k.toml names: must be a list of strings, got 'a'"),
        ({"counts": {"a": "1"}}, "k.toml counts: must be a table of integers"),
        ({"counts": [1]}, "k.toml counts: must be a table of integers, got [1]"),
        ({"mode": "c"}, "k.toml mode: must be one of 'a', 'b', got 'c'"),
        ({"inner": 3}, "k.toml inner: must be a table, got 3"),
        ({"inner": {"level": 10}}, "k.toml [inner] level: must be an integer in [0, 9], got 10"),
        ({"inner": {"depth": 1}}, "k.toml [inner]: unknown settings: depth"),
        ({"colour": 1}, "k.toml: unknown settings: colour"),
        ([1, 2], "k.toml: must be a table, got [1, 2]"),
    ],
)
def test_from_table_checks_each_annotation(table, says):
    with pytest.raises(ConfigError) as e:
        from_table(Kinds, table, "k.toml")
    assert str(e.value) == says or says in str(e.value)


def test_from_table_converts_what_fits():
    k = from_table(
        Kinds,
        {"ratio": 2, "maybe": 1, "pair": [1, 2.5], "mode": "b", "inner": {"level": 3}, "counts": {"a": 1}},
        "k.toml",
    )
    assert k.ratio == 2.0 and isinstance(k.ratio, float) and isinstance(k.maybe, float)
    assert k.pair == (1.0, 2.5) and k.mode == "b" and k.inner == Inner(3) and k.counts == {"a": 1}
    assert from_table(Kinds, {}, "k.toml") == Kinds()


# everything shipped still loads

ROOT = Path(__file__).parent.parent


@pytest.mark.parametrize(
    "path", sorted((ROOT / "hil_tests" / "scenarios").glob("*.toml")), ids=lambda p: p.stem
)
def test_shipped_scenarios_load(path):
    from econav.sil import load_scenario

    scn = load_scenario(path)
    assert scn.name == path.stem and scn.policy_path.is_file()


@pytest.mark.parametrize("path", sorted((ROOT / "configs").glob("*.toml")), ids=lambda p: p.stem)
def test_shipped_training_configs_load(path):
    from econav.tomlfile import read_toml
    from econav.training.agent import DQNConfig

    table = read_toml(path)
    if path.stem == "goal":  # the goal-conditioned task's config (econav train --goal)
        from econav.training.goal_dqn import GoalTrainConfig

        goal = from_table(GoalTrainConfig, table, str(path))
        assert goal.dqn().algo == "ad-dueling" and goal.envs == 2
        assert {k: v for k, v in goal.dqn().to_dict().items() if k in table["agent"]} == table["agent"]
        return
    cfg = from_table(DQNConfig, table, str(path))
    assert {k: v for k, v in cfg.to_dict().items() if k in table} == table


@pytest.mark.parametrize(
    "path", sorted((ROOT / "configs" / "experiments").glob("*.toml")), ids=lambda p: p.stem
)
def test_shipped_experiments_load(path):
    from econav.training.experiments import load_experiment

    exp = load_experiment(path, base=ROOT)
    assert exp.cells()


@pytest.mark.parametrize(
    ("args", "names"),
    [
        (["sim", "--world", "desert", "--noise-seed", "-1"], "--noise-seed"),
        (["sim", "--world", "desert", "--noise-seed", str(2**40)], "--noise-seed"),
        (["sim", "--world", "desert", "--max-seconds", "inf"], "--max-seconds"),
        (["run", "--policy", "policies/desert.onnx", "--max-seconds", "inf"], "--max-seconds"),
        (["run", "--policy", "policies/desert.onnx", "--no-telemetry", "--can-port", "70000"], "--can-port"),
        (["run", "--policy", "policies/desert.onnx", "--no-telemetry", "--can-port", "0"], "--can-port"),
    ],
)
def test_sim_and_run_flags_are_refused_by_name(capsys, args, names):
    assert main(args) == 2
    err = capsys.readouterr().err
    assert names in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
