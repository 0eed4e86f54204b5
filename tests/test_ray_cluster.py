"""The experiment grid on a two-node Ray cluster on loopback (extra [cluster]).

Each node is a ``ray start --block`` process with its own address (127.0.0.2 the head,
127.0.0.3 the second node), working folder, Ray temp folder and TMPDIR (where the cells' scratch
folders go), and the driver is ``econav experiments`` in a third folder: nothing a cell writes
on a node is where the driver looks, so the driver has a cell's results only if they came back
with the cell. The cluster uses token authentication (a random token in the environment of
every process) and keeps to the loopback addresses it is given; every process started here is
stopped by its process id at the end, however the test ends.

1. The smoke grid with a worker SIGKILLed mid-cell and a started cell on the driver (a DQN run
   stopped after 3 episodes, as an interrupted run leaves it): every cell's files reach the
   driver, the killed cell is run again, the started one resumes, and the tables, metrics,
   evaluations and networks equal a local run of the same seeded grid.
2. Faults, no retries: a cell that raises (a corrupt checkpoint on the driver) is reported with
   its error, a cell whose worker dies is reported as failed, a done cell is left alone; exit 1.
3. Ctrl-C (SIGINT) while a cell runs: exit 130, the cell is cancelled on its node (its worker
   ends it and its scratch folder goes), the finished cells stay.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import zipfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

pytest.importorskip("ray")

import torch

from econav.training.experiments import Experiment, load_experiment

REPO = Path(__file__).resolve().parents[1]
SMOKE = REPO / "configs" / "experiments" / "smoke.toml"
HEAD_IP, NODE_IP = "127.0.0.2", "127.0.0.3"
BIN = Path(sys.executable).parent
CELL = "desert", "ppo", 0
"""The cell whose worker the test kills (the smoke grid's longest, ~10 s of one core)."""
TITLE = "ray::econav-cell desert/ppo/s0"
"""That cell's worker's process title while it runs it (the Ray task's name)."""


def _free_port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def _wait(what: str, ready: Callable[[], bool], timeout: float, poll: float = 0.1) -> None:
    end = time.monotonic() + timeout
    while not ready():
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(poll)


class Node:
    """One Ray node: ``ray start --block`` in its own folder, session and process group."""

    def __init__(self, base: Path, name: str, args: list[str], env: dict[str, str]) -> None:
        self.dir = base / name
        self.tmp = self.dir / "tmp"  # TMPDIR: the cells' scratch folders
        self.tmp.mkdir(parents=True)
        self.log = self.dir / "ray-start.log"
        # Ray's head asks the cloud's metadata address which cloud it runs on unless the home
        # folder holds a cluster config that says; this one says none
        (self.dir / "ray_bootstrap_config.yaml").write_text("provider:\n  type: local\n")
        with self.log.open("w") as out:
            self.proc = subprocess.Popen(
                [str(BIN / "ray"), "start", "--block", "--disable-usage-stats", "--num-cpus", "1",
                 "--num-gpus", "0", "--object-store-memory", str(200 * 2**20),
                 "--temp-dir", str(self.dir / "ray"), *args],
                cwd=self.dir, env={**env, "TMPDIR": str(self.tmp), "HOME": str(self.dir)}, stdout=out,
                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True,
            )  # fmt: skip

    def started(self) -> bool:
        if self.proc.poll() is not None:
            raise AssertionError(f"ray start exited {self.proc.returncode}:\n{self.log.read_text()[-3000:]}")
        return "Ray runtime started" in self.log.read_text()

    def scratch(self) -> list[Path]:
        return sorted(self.tmp.glob("econav-cell-*"))

    def stop(self) -> None:
        """SIGTERM to ``ray start --block`` stops the node's processes; whatever is left of its
        process group after 30 s is killed."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        with contextlib.suppress(ProcessLookupError):  # the group is empty
            os.killpg(self.proc.pid, signal.SIGKILL)


@dataclass
class Cluster:
    nodes: list[Node]
    env: dict[str, str]
    """The environment of every process of the cluster and of its drivers."""
    address: str
    """The head's HOST:PORT."""
    driver: Path
    """The driver's working folder."""


@pytest.fixture(scope="module")
def cluster() -> Iterator[Cluster]:
    # a short base folder: Ray's socket paths beneath --temp-dir must stay under 108 characters
    base = Path(tempfile.mkdtemp(prefix="econav-ray-", dir="/tmp"))
    env = {
        **os.environ,
        "RAY_USAGE_STATS_ENABLED": "0",
        # with usage stats off the head still posts "disabled" to this address: a closed loopback port
        "RAY_USAGE_STATS_REPORT_URL": f"http://127.0.0.1:{_free_port('127.0.0.1')}/",
        "RAY_AUTH_TOKEN": secrets.token_hex(32),
        "PYTHONUNBUFFERED": "1",
    }
    port = _free_port(HEAD_IP)
    nodes: list[Node] = []
    try:
        head = ["--head", "--node-ip-address", HEAD_IP, "--port", str(port), "--include-dashboard=false"]
        nodes.append(Node(base, "head", head, env))
        _wait("the head node", nodes[0].started, 90)
        nodes.append(
            Node(base, "node2", ["--address", f"{HEAD_IP}:{port}", "--node-ip-address", NODE_IP], env)
        )
        _wait("the second node", nodes[1].started, 90)
        (base / "driver").mkdir()
        yield Cluster(nodes, env, f"{HEAD_IP}:{port}", base / "driver")
    finally:
        for n in reversed(nodes):
            n.stop()
        shutil.rmtree(base, ignore_errors=True)


def _titled(c: Cluster, title: str) -> list[int]:
    """Process ids of this cluster's processes (their TMPDIR is one of its nodes') whose command
    line (a Ray worker's process title) starts with ``title``: another test run's cluster on the
    same machine has workers of the same title."""
    ours = {f"TMPDIR={n.tmp}".encode() for n in c.nodes}
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().split(b"\0")[0].decode(errors="replace")
                env = set((d / "environ").read_bytes().split(b"\0")) if cmd.startswith(title) else set()
            except OSError:
                continue
            if env & ours:
                pids.append(int(d.name))
    return pids


def _training(nodes: list[Node], old: set[Path], episodes: int = 2) -> bool:
    """The ppo cell is training on some node: a scratch folder not in ``old`` holds its
    metrics.csv with ``episodes`` rows."""
    for n in nodes:
        for s in set(n.scratch()) - old:
            m = s / "smoke" / "cells" / "/".join(CELL[:2]) / f"s{CELL[2]}" / "metrics.csv"
            if m.exists() and len(m.read_text().splitlines()) > episodes:
                return True
    return False


@contextlib.contextmanager
def _sigint_not_ignored() -> Iterator[None]:
    """While a child starts: SIGINT handled, not ignored, here. A child inherits an ignored SIGINT
    (a background job of a non-interactive shell ignores it) and Python keeps it ignored, so the
    driver would never see the test's Ctrl-C; a handled one is reset to the default at exec.
    (Not ``preexec_fn``: it is unsafe where the parent has threads.)"""
    ignored = signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    if ignored:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        if ignored:
            signal.signal(signal.SIGINT, signal.SIG_IGN)


def _driver(c: Cluster, results: str, *extra: str) -> tuple[subprocess.Popen[bytes], Path]:
    """``econav experiments`` on the smoke grid, in the driver's folder; its output goes to a file."""
    out = c.driver / f"{results}.log"
    with out.open("w") as f, _sigint_not_ignored():
        proc = subprocess.Popen(
            [str(BIN / "econav"), "experiments", str(SMOKE), "--ray-address", c.address, "--results", results,
             *extra],
            cwd=c.driver, env=c.env, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
        )  # fmt: skip
    return proc, out


def _scratch(c: Cluster) -> set[Path]:
    return {s for n in c.nodes for s in n.scratch()}


def _kill_cell_worker(c: Cluster) -> int:
    pids = _titled(c, TITLE)
    assert len(pids) == 1, f"one worker runs {TITLE}, found {pids}"
    os.kill(pids[0], signal.SIGKILL)
    return pids[0]


def _start_dqn_cell(exp: Experiment) -> None:
    """Leave the dqn cell on the driver as an interrupted run does: a checkpoint after 3 episodes."""
    from econav.training.agent import DQNConfig
    from econav.training.dqn import train

    w, a, s = "desert", "dqn", 0
    cfg = DQNConfig(**{**exp.cell_config(w), "algo": a, "world": w, "seed": s, "total_steps": exp.steps})
    train(cfg, exp.cell_dir(w, a, s), progress=False, stop_after=150)


def _without_wall(d: object) -> object:
    """JSON content less its wall-clock figures (train wall_s, train_min)."""
    if isinstance(d, dict):
        return {k: _without_wall(v) for k, v in d.items() if k not in ("wall_s", "train_min")}
    if isinstance(d, list):
        return [_without_wall(v) for v in d]
    return d


def _same_networks(a: Path, b: Path, algo: str) -> None:
    if algo == "ppo":
        with zipfile.ZipFile(a / "ppo.zip") as za, zipfile.ZipFile(b / "ppo.zip") as zb:
            assert za.read("policy.pth") == zb.read("policy.pth")
        return
    ca, cb = (torch.load(p / "checkpoint.pt", weights_only=False) for p in (a, b))
    for part in ("online", "target"):
        assert ca[part].keys() == cb[part].keys()
        for k, v in ca[part].items():
            assert torch.equal(v, cb[part][k]), f"{algo} {part} {k}"
    assert ca["state"]["step"] == cb["state"]["step"] == 300


@pytest.fixture(scope="module")
def local(smoke: Experiment) -> Experiment:
    """The smoke grid run on this machine (tests/conftest.py)."""
    return smoke


def test_grid_on_two_nodes_with_a_killed_worker_equals_a_local_run(cluster, local):
    exp = load_experiment(SMOKE, root=cluster.driver / "results")
    _start_dqn_cell(exp)
    old = _scratch(cluster)
    t0 = time.monotonic()
    proc, out = _driver(cluster, "results")
    try:
        _wait("the ppo cell to train", lambda: _training(cluster.nodes, old) or proc.poll() is not None, 180)
        assert proc.poll() is None, out.read_text()
        _kill_cell_worker(cluster)
        assert proc.wait(300) == 0, out.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
    wall = time.monotonic() - t0
    log = out.read_text()
    print(f"cluster grid with a killed worker: {wall:.1f} s\n{log}")
    assert "smoke: 3 cells, 0 done, 3 to run" in log
    lines = [ln.rstrip() for ln in log.splitlines() if "seed 0: success" in ln]
    assert len(lines) == 3, log
    assert {ln[ln.rindex("[") + 1 : -1] for ln in lines} == {HEAD_IP, NODE_IP}, "cells ran on both nodes"
    # the killed attempt's scratch folder stays on its node; every finished attempt removed its own
    killed = _scratch(cluster) - old
    assert len(killed) == 1
    for s in killed:
        shutil.rmtree(s)
    for w, a, s in exp.cells():
        here, there = local.cell_dir(w, a, s), exp.cell_dir(w, a, s)
        assert sorted(p.name for p in here.iterdir()) == sorted(p.name for p in there.iterdir())
        assert (here / "metrics.csv").read_bytes() == (there / "metrics.csv").read_bytes(), (w, a, s)
        ev_here, ev_there = (json.loads((d / "eval.json").read_text()) for d in (here, there))
        assert _without_wall(ev_here) == _without_wall(ev_there), (w, a, s)
        _same_networks(here, there, a)
    tables = [json.loads((e.out / "tables.json").read_text()) for e in (local, exp)]
    assert _without_wall(tables[0]) == _without_wall(tables[1])
    for fig in ("fig5_paths_desert.png", "fig6_rewards_desert.png"):
        assert (exp.out / fig).stat().st_size > 10_000


def test_a_cell_that_raises_or_dies_is_reported_and_the_others_go_on(cluster, local):
    exp = load_experiment(SMOKE, root=cluster.driver / "faults")
    shutil.copytree(local.cell_dir("desert", "ad-dueling", 0), exp.cell_dir("desert", "ad-dueling", 0))
    done = {p: p.stat().st_mtime_ns for p in exp.cell_dir("desert", "ad-dueling", 0).iterdir()}
    exp.cell_dir("desert", "dqn", 0).mkdir(parents=True)
    (exp.cell_dir("desert", "dqn", 0) / "checkpoint.pt").write_bytes(b"not a checkpoint")
    old = _scratch(cluster)
    proc, out = _driver(cluster, "faults", "--retries", "0")
    try:
        _wait("the ppo cell to train", lambda: _training(cluster.nodes, old) or proc.poll() is not None, 180)
        assert proc.poll() is None, out.read_text()
        _kill_cell_worker(cluster)
        assert proc.wait(120) == 1, out.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
    log = out.read_text()
    print(log)
    assert "smoke: 3 cells, 1 done, 2 to run" in log
    # named by the driver's path of the file it shipped
    shipped = "faults/smoke/cells/desert/dqn/s0/checkpoint.pt"
    assert f"desert  dqn           seed 0: FAILED: CheckpointError: {shipped}" in log
    assert "desert  ppo           seed 0: FAILED: " in log and "(after" not in log  # no retries
    assert "smoke: 2 of 2 cells failed:" in log
    assert not (exp.cell_dir("desert", "ppo", 0) / "eval.json").exists()
    assert {p: p.stat().st_mtime_ns for p in exp.cell_dir("desert", "ad-dueling", 0).iterdir()} == done
    assert set(json.loads((exp.out / "tables.json").read_text())["desert"]["rows"]) == {"ad-dueling"}
    for s in _scratch(cluster) - old:  # the killed attempt's
        shutil.rmtree(s)


def test_ctrl_c_cancels_the_cells_in_flight_and_keeps_the_finished(cluster, local):
    exp = load_experiment(SMOKE, root=cluster.driver / "interrupted")
    for a in ("dqn", "ad-dueling"):
        shutil.copytree(local.cell_dir("desert", a, 0), exp.cell_dir("desert", a, 0))
    old = _scratch(cluster)
    proc, out = _driver(cluster, "interrupted")
    try:
        _wait("the ppo cell to train", lambda: _training(cluster.nodes, old) or proc.poll() is not None, 180)
        assert proc.poll() is None, out.read_text()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(120) == 130, out.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
    log = out.read_text()
    print(log)
    assert "smoke: interrupted: 0 cells finished and kept, 1 not finished" in log
    _wait("the cancelled cell's worker to end it", lambda: not _titled(cluster, TITLE), 30)
    _wait("the cancelled cell's scratch folder to go", lambda: _scratch(cluster) <= old, 30)
    assert not exp.cell_dir("desert", "ppo", 0).exists()
    for a in ("dqn", "ad-dueling"):
        assert (exp.cell_dir("desert", a, 0) / "eval.json").exists()
