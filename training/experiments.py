"""The experiment grid (algorithms x worlds x seeds) and the paper's tables and figures from it.

An experiment file (TOML):

    name = "paper"                  # results/<name>/
    algos = ["dqn", "ddqn", "dueling", "attn-dueling", "per-dueling", "ad-dueling", "ppo"]
    worlds = ["desert", "forest", "rocky"]
    seeds = [0, 1, 2]
    steps = 80000                   # env steps per cell
    eval_episodes = 20              # greedy episodes per cell, from the default start
    [config]                        # DQNConfig fields for every cell (PPO takes env and reward)
    file = "configs/ship.toml"      # optional base file, then the keys below override it
    [config.world.forest]           # per-world overrides (same shape)
    file = "configs/ship-obstacles.toml"

Each cell trains in results/<name>/cells/<world>/<algo>/s<seed>/ (resumable: an interrupted
cell continues), then writes eval.json there; a cell with an eval.json is done and skipped.
Cells run in local processes (``jobs`` at a time); with a Ray address they go to the cluster
(extra ``[cluster]``, docs/cluster.md): each cell trains in a scratch folder of the node that
runs it, starting from the files the driver holds for it, and returns every file of its folder
to the driver, which writes them into its own results/<name>/ (eval.json last), so a grid run
on a cluster resumes, reports and plots as a local one. Either way a cell that raises is
reported with its error while the others go on; on Ray a cell whose worker dies is retried.
:func:`report` then writes, from whatever cells are done:

* tables.md / tables.json: per world (paper Tables 3-5) average energy, path length and success
  rate per algorithm (mean over seeds), AD-Dueling's energy improvement over each in %, and the
  oracle's minimum and shortest routes beside them, with what the minimum-energy route costs
  when driven (:func:`econav.training.tracker.driven_minimum`);
* fig5_paths_<world>.png: each algorithm's greedy path over the terrain (seed 0, episode 0);
* fig6_rewards_<world>.png: episode return against env steps per algorithm (mean over seeds,
  smoothed over 20 episodes).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import re
import shutil
import tempfile
import warnings
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np

from econav.errors import ExperimentError
from econav.firmware_sim.worldgen import KINDS
from econav.jsonout import dumps as json_dumps
from econav.tomlfile import check_range, check_seed, from_table, read_toml
from econav.training.agent import ALGOS, MAX_STEPS
from econav.training.dqn import METRICS

ALL_ALGOS = (*ALGOS, "ppo")


@dataclass(frozen=True)
class Experiment:
    """A grid of cells (world x algorithm x seed) and the settings its cells share."""

    name: str
    """Names the results folder: results/<name>/."""
    algos: tuple[str, ...]
    """Algorithms, each one of ALL_ALGOS."""
    worlds: tuple[str, ...]
    """World kinds."""
    seeds: tuple[int, ...]
    """Training seeds, each in [0, 2**32)."""
    steps: int
    """Env steps per cell."""
    eval_episodes: int
    """Greedy evaluation episodes per cell."""
    config: dict[str, Any] = field(default_factory=dict)
    """DQNConfig fields of every cell (its ``file`` already read)."""
    world_config: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Per world: DQNConfig fields over ``config`` (tables merged key by key)."""
    driven: bool = True
    """The tables' "oracle min-energy, driven" row (the cheapest of the 12 tracker drives of
    :func:`econav.training.tracker.driven_minimum`, ~40 s of one core a world); false leaves it
    out of tables.md and its keys out of tables.json (the smoke grid, whose tables are for trying
    the runner). Where it is run and no drive arrives, the keys are null."""
    root: Path = Path("results")

    def __post_init__(self) -> None:
        if self.name.strip() in ("", ".", "..") or "/" in self.name or "\\" in self.name:
            raise ValueError(f"name: must be a plain folder name (results/<name>/), got {self.name!r}")
        for what, given, allowed in (("algos", self.algos, ALL_ALGOS), ("worlds", self.worlds, KINDS)):
            if not given:
                raise ValueError(f"{what}: must name at least one, got []")
            bad = [x for x in given if x not in allowed]
            if bad:
                raise ValueError(f"{what}: unknown {what} {bad}; choose from {', '.join(allowed)}")
        if not self.seeds:
            raise ValueError("seeds: must name at least one, got []")
        for s in self.seeds:
            check_seed(s, "seeds")
        lists: dict[str, tuple[object, ...]] = {
            "algos": self.algos,
            "worlds": self.worlds,
            "seeds": self.seeds,
        }
        for what, items in lists.items():
            if len(set(items)) < len(items):
                raise ValueError(f"{what}: each at most once, got {list(items)}")
        check_range(self.steps, "steps", 1, MAX_STEPS)
        check_range(self.eval_episodes, "eval_episodes", 1)

    @property
    def out(self) -> Path:
        return self.root / self.name

    def cells(self) -> list[tuple[str, str, int]]:
        return [(w, a, s) for w in self.worlds for a in self.algos for s in self.seeds]

    def only(self, worlds: list[str] | None, algos: list[str] | None) -> list[tuple[str, str, int]]:
        """The cells of the given worlds and algorithms (None = all); ExperimentError for others."""
        for name, given, have in (("worlds", worlds, self.worlds), ("algos", algos, self.algos)):
            bad = sorted(set(given or []) - set(have))
            if bad:
                raise ExperimentError(f"{name} {bad} are not in the experiment ({', '.join(have)})")
        return [c for c in self.cells() if (not worlds or c[0] in worlds) and (not algos or c[1] in algos)]

    def cell_dir(self, world: str, algo: str, seed: int) -> Path:
        return self.out / "cells" / world / algo / f"s{seed}"

    def cell_config(self, world: str) -> dict[str, Any]:
        merged = {**self.config}
        for k, v in self.world_config.get(world, {}).items():
            under = merged.get(k, {})
            merged[k] = {**under, **v} if isinstance(v, dict) and isinstance(under, dict) else v
        return merged


GRID_KEYS = ("algo", "seed", "total_steps")
"""DQNConfig fields each cell takes from the grid (algos, seeds, steps; the world from worlds):
an experiment's [config] tables may not set them."""


def _load_config_table(table: dict[str, Any], base: Path, where: str) -> dict[str, Any]:
    """A [config] table with its ``file`` read and merged under it."""
    table = dict(table)
    for k in GRID_KEYS:
        if k in table:
            raise ExperimentError(f"{where} {k}: set by the grid (algos, seeds, steps), not by [config]")
    out: dict[str, Any] = {}
    if "file" in table:
        name = table.pop("file")
        if not isinstance(name, str):
            raise ExperimentError(f"{where} file: must be a string (a TOML file), got {name!r}")
        path = Path(name) if Path(name).is_absolute() else (base / name).resolve()
        out = read_toml(path, ExperimentError, label="config file")
    for k, v in table.items():
        out[k] = {**out.get(k, {}), **v} if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def load_experiment(path: str | Path, root: str | Path = "results", base: str | Path = ".") -> Experiment:
    """Read and check an experiment file (paths in it are relative to ``base``): its settings, and
    every cell's DQNConfig (PPO cells take its env, reward and gamma); ExperimentError naming the
    file, the table and the setting at fault."""
    from econav.training.agent import DQNConfig

    raw = read_toml(path, ExperimentError)
    known = {"name", "algos", "worlds", "seeds", "steps", "eval_episodes", "driven", "config"}
    unknown = set(raw) - known
    if unknown:
        raise ExperimentError(f"{path}: unknown settings: {', '.join(sorted(unknown))}")
    missing = {"algos", "worlds", "seeds", "steps"} - set(raw)
    if missing:
        raise ExperimentError(f"{path}: missing settings: {', '.join(sorted(missing))}")
    cfg = raw.pop("config", {})
    if not isinstance(cfg, dict):
        raise ExperimentError(f"{path} config: must be a table ([config]), got {cfg!r}")
    cfg = dict(cfg)
    per_world = cfg.pop("world", {})
    if not (isinstance(per_world, dict) and all(isinstance(t, dict) for t in per_world.values())):
        raise ExperimentError(
            f"{path} [config] world: must hold per-world tables ([config.world.<world>]), got {per_world!r}"
        )
    bad = sorted(set(per_world) - set(KINDS))
    if bad:
        raise ExperimentError(f"{path} [config.world]: unknown worlds {bad}; choose from {', '.join(KINDS)}")
    base = Path(base)
    values = {
        "name": Path(path).stem,
        "eval_episodes": 20,
        **raw,
        "config": _load_config_table(cfg, base, f"{path} [config]"),
        "world_config": {
            w: _load_config_table(t, base, f"{path} [config.world.{w}]") for w, t in per_world.items()
        },
        "root": Path(root),
    }
    exp = from_table(Experiment, values, str(path), ExperimentError)
    dqn_algos = [a for a in exp.algos if a in ALGOS] or ["dqn"]
    for w in exp.worlds:
        tables = ["config", *(["config.world." + w] if w in per_world else [])]
        files = [t["file"] for t in (cfg, per_world.get(w, {})) if "file" in t]
        where = f"{path} [{' + '.join(tables)}]" + (f" (with {', '.join(files)})" if files else "")
        for a in dqn_algos:
            cell = {
                **exp.cell_config(w),
                "algo": a,
                "world": w,
                "seed": exp.seeds[0],
                "total_steps": exp.steps,
            }
            from_table(DQNConfig, cell, where, ExperimentError)
    return exp


def run_cell(exp: Experiment, world: str, algo: str, seed: int, threads: int = 1) -> dict[str, Any]:
    """Train and evaluate one cell (resuming a started one) with torch on ``threads`` threads;
    returns its eval.json content."""
    import torch

    from econav.training.env import EnvConfig
    from econav.training.evaluate import evaluate

    torch.set_num_threads(threads)
    d = exp.cell_dir(world, algo, seed)
    done = d / "eval.json"
    if done.exists():
        recorded: dict[str, Any] = json.loads(done.read_text())
        return recorded
    d.mkdir(parents=True, exist_ok=True)
    cfg = exp.cell_config(world)
    if algo == "ppo":
        from econav.training.ppo import PPOConfig, ppo_policy, train_ppo

        pcfg = PPOConfig(world=world, seed=seed, total_steps=exp.steps, env=cfg.get("env", {}),
                         reward=cfg.get("reward", {}), gamma=cfg.get("gamma", 0.99))  # fmt: skip
        summary = train_ppo(pcfg, d, threads=threads)
        policy = ppo_policy(d / "ppo.zip")
        summary["evaluated"] = "ppo.zip"
        env_cfg = pcfg.env
    else:
        from econav.training.agent import DQNConfig, greedy_action
        from econav.training.checkpoint import policy_from_checkpoint
        from econav.training.dqn import train

        dcfg = DQNConfig(**{**cfg, "algo": algo, "world": world, "seed": seed, "total_steps": exp.steps})
        summary = train(dcfg, d, progress=False, threads=threads)
        # with in-training evaluations (eval_every) the cell is scored on the best of them, as
        # a shipped policy is; otherwise on the final network
        network = d / "best.pt" if dcfg.eval_every and (d / "best.pt").exists() else d / "checkpoint.pt"
        summary["evaluated"] = network.name
        _, net = policy_from_checkpoint(network)
        policy = lambda obs: greedy_action(net, obs)  # noqa: E731
        env_cfg = dcfg.env
    eval_env = EnvConfig(**env_cfg).without_training_aids()  # default start only
    result = evaluate(policy, world, exp.eval_episodes, seed=10_000, env_config=eval_env)
    path = _greedy_path(policy, world, eval_env)
    report = {
        "world": world,
        "algo": algo,
        "seed": seed,
        "train": summary | {"config": None},
        **result.to_dict(),
    }
    report["path"] = path
    done.write_text(json_dumps(report, indent=2))
    return report


def _greedy_path(policy: Callable[[Any], int], world: str, env_cfg: Any) -> list[list[float]]:
    from econav.training.env import EconavEnv

    env = EconavEnv(world, config=env_cfg)
    try:
        obs, info = env.reset(seed=10_000)
        points = [list(info["position"])]
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(policy(obs))
            points.append(list(info["position"]))
            done = term or trunc
    finally:
        env.close()
    return points


Cell = tuple[str, str, int]
"""(world, algo, seed)."""

SCRATCH_PREFIX = "econav-cell-"
"""A Ray cell's scratch folder, in its node's temp folder (TMPDIR): econav-cell-<random>/."""

CANCEL_GRACE_S = 30.0
"""After Ctrl-C, how long the cancelled Ray cells get to unwind (their scratch folders removed)
before their workers are killed."""


@dataclass(frozen=True)
class CellFailure:
    """A cell that did not finish: it raised, or its worker died more often than retried."""

    cell: Cell
    """(world, algo, seed)."""
    error: str
    """The error, as ``Type: message``."""

    def line(self) -> str:
        w, a, s = self.cell
        return f"  {w:<7} {a:<13} seed {s}: FAILED: {self.error}"


def cell_files(d: Path) -> dict[str, bytes]:
    """Every file under a cell folder, by its path relative to the folder (``/``-separated)."""
    if not d.is_dir():
        return {}
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def store_cell_files(d: Path, files: dict[str, bytes]) -> None:
    """Write a cell's files (as :func:`cell_files` gives them) into ``d``, each atomically and
    eval.json, the mark of a done cell, last; ExperimentError for a name that would leave ``d``."""
    for name in files:
        parts = PurePosixPath(name).parts
        if not parts or PurePosixPath(name).is_absolute() or ".." in parts or "\\" in name:
            raise ExperimentError(f"cell file {name!r}: not a plain path inside the cell folder")
    for name in sorted(files, key=lambda n: n == "eval.json"):
        path = d.joinpath(*PurePosixPath(name).parts)
        path.parent.mkdir(parents=True, exist_ok=True)
        part = path.with_name(path.name + ".part")
        part.write_bytes(files[name])
        os.replace(part, path)


def _cell_job(args: tuple[Experiment, str, str, int, int]) -> tuple[str, str, int, dict[str, Any]]:
    exp, w, a, s, threads = args
    return w, a, s, run_cell(exp, w, a, s, threads)


def _ray_cell(
    exp: Experiment, cell: Cell, shipped: dict[str, bytes], threads: int
) -> tuple[dict[str, bytes], str]:
    """One cell on a Ray worker: in a scratch folder of its node, from the files the driver
    shipped (a started cell resumes); returns every file of the cell folder and the node's id.
    The scratch folder goes when the cell ends, however it ends (a killed worker's stays in the
    node's temp folder)."""
    import ray

    scratch = Path(tempfile.mkdtemp(prefix=SCRATCH_PREFIX))
    try:
        here = dataclasses.replace(exp, root=scratch)
        d = here.cell_dir(*cell)
        store_cell_files(d, shipped)
        run_cell(here, *cell, threads=threads)
        return cell_files(d), str(ray.get_runtime_context().get_node_id())
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


class _Progress:
    """A bar over the cells to run (on a terminal) and one log line per finished cell."""

    def __init__(self, total: int, log: Callable[[str], None], bar: bool) -> None:
        from tqdm import tqdm  # type: ignore[import-untyped]  # tqdm ships no annotations

        self._tqdm = tqdm
        self.log = log
        self.failures: list[CellFailure] = []
        self.finished = 0
        self.bar = tqdm(total=total, unit="cell", disable=None if bar else True, dynamic_ncols=True)

    def _line(self, text: str) -> None:
        with self._tqdm.external_write_mode():
            self.log(text)
        self.bar.update(1)

    def done(self, cell: Cell, result: dict[str, Any], where: str = "") -> None:
        self.finished += 1
        self._line(_cell_line(*cell, result) + (f" [{where}]" if where else ""))

    def failed(self, cell: Cell, error: str) -> None:
        self.failures.append(CellFailure(cell, error))
        self._line(self.failures[-1].line())
        self.bar.set_postfix(failed=len(self.failures))

    def close(self) -> None:
        self.bar.close()


def _error(e: BaseException) -> str:
    first = (str(e).strip().splitlines() or [""])[0]
    return f"{type(e).__name__}: {first}" if first else type(e).__name__


def run_experiment(
    exp: Experiment,
    jobs: int = 1,
    ray_address: str | None = None,
    log: Callable[[str], None] = print,
    cells: list[tuple[str, str, int]] | None = None,
    *,
    cpus_per_cell: int = 1,
    retries: int = 2,
    progress: bool = False,
) -> list[CellFailure]:
    """Run every cell (of ``cells``, default all) not done yet, ``jobs`` at a time (or on a Ray
    cluster, ``cpus_per_cell`` CPUs each, a cell whose worker dies retried up to ``retries``
    times), then the report of all done cells. A cell that raises is logged with its error and
    the others go on; returns the cells that failed. ``progress``: a bar over the cells on a
    terminal. Ctrl-C (KeyboardInterrupt) stops the run, cancelling the cells in flight; the
    finished ones are kept."""
    chosen = exp.cells() if cells is None else cells
    todo = [c for c in chosen if not (exp.cell_dir(*c) / "eval.json").exists()]
    log(f"{exp.name}: {len(chosen)} cells, {len(chosen) - len(todo)} done, {len(todo)} to run")
    bar = _Progress(len(todo), log, progress)
    try:
        if ray_address:
            _run_on_ray(exp, todo, ray_address, bar, cpus_per_cell, retries)
        elif jobs <= 1:
            for c in todo:
                try:
                    r = run_cell(exp, *c, threads=cpus_per_cell)
                except Exception as e:  # reported with the cell; the others go on
                    bar.failed(c, _error(e))
                else:
                    bar.done(c, r)
        else:
            with ProcessPoolExecutor(max_workers=jobs) as pool:
                futures = {pool.submit(_cell_job, (exp, *c, cpus_per_cell)): c for c in todo}
                for fut in as_completed(futures):
                    try:
                        w, a, s, r = fut.result()
                    except Exception as e:
                        bar.failed(futures[fut], _error(e))
                    else:
                        bar.done((w, a, s), r)
    except KeyboardInterrupt:
        bar.close()
        log(f"{exp.name}: interrupted: {bar.finished} cells finished and kept, "
            f"{len(todo) - bar.finished - len(bar.failures)} not finished (run again to go on)")  # fmt: skip
        raise
    bar.close()
    report(exp)
    if bar.failures:
        log(f"{exp.name}: {len(bar.failures)} of {len(todo)} cells failed:")
        for f in bar.failures:
            log(f.line())
    return bar.failures


@contextmanager
def _ray_connection(address: str) -> Iterator[None]:
    """ray.init (unless this process is connected already) and its ray.shutdown. Workers' output
    stays in each node's Ray logs: the driver prints one line per cell."""
    import ray  # extra [cluster]

    ours = not ray.is_initialized()
    if ours:
        ray.init(address=address, log_to_driver=False)
    try:
        yield
    finally:
        if ours:
            ray.shutdown()


def _node_addresses() -> dict[str, str]:
    """The cluster's nodes: id -> address."""
    import ray

    nodes = ray.nodes()  # type: ignore[no-untyped-call]  # ray leaves it unannotated
    return {str(n["NodeID"]): str(n["NodeManagerAddress"]) for n in nodes}


def _run_on_ray(
    exp: Experiment, todo: list[Cell], address: str, bar: _Progress, cpus_per_cell: int, retries: int
) -> None:
    """Hand the cells to Ray and take each one's files home as it finishes."""
    import ray
    from ray.exceptions import RayError, RayTaskError

    with _ray_connection(address):
        remote = ray.remote(_ray_cell)
        nodes = _node_addresses()  # for the log lines
        pending: dict[Any, Cell] = {}
        for c in todo:
            task = remote.options(
                name="econav-cell " + "/".join((c[0], c[1], f"s{c[2]}")),  # the worker's process title
                num_cpus=cpus_per_cell,
                max_retries=retries,  # a worker or node that dies: run the cell again
                retry_exceptions=False,  # a cell that raises would raise again: report it
            )
            pending[task.remote(exp, c, cell_files(exp.cell_dir(*c)), cpus_per_cell)] = c
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    c = pending.pop(ref)
                    try:
                        files, node = ray.get(ref)
                        store_cell_files(exp.cell_dir(*c), files)
                        if node not in nodes:  # a node that joined after the start
                            nodes = _node_addresses()
                    except RayTaskError as e:  # the cell raised: the error it raised, on the driver's paths
                        cause = getattr(e, "cause", None)
                        error = _error(cause) if isinstance(cause, BaseException) else _error(e)
                        bar.failed(c, re.sub(rf"\S*{SCRATCH_PREFIX}\w+/", f"{exp.root}/", error))
                    except (RayError, ExperimentError) as e:  # its worker died, and every retry's
                        bar.failed(c, _error(e) + (f" (after {retries} retries)" if retries else ""))
                    else:
                        bar.done(c, json.loads(files["eval.json"]), nodes.get(node, node))
        except KeyboardInterrupt:
            refs = list(pending)
            for ref in refs:
                ray.cancel(ref)  # KeyboardInterrupt in a running cell; a queued one never starts
            if refs:
                _, stuck = ray.wait(refs, num_returns=len(refs), timeout=CANCEL_GRACE_S)
                for ref in stuck:
                    ray.cancel(ref, force=True)
            raise


def _cell_line(w: str, a: str, s: int, r: dict[str, Any]) -> str:
    energy = "-" if r["energy_mean"] is None else f"{r['energy_mean']:.2f}"
    return (f"  {w:<7} {a:<13} seed {s}: success {r['success_rate']:.0%}, energy {energy} u, "
            f"{r['train']['wall_s'] / 60:.1f} min")  # fmt: skip


def _done_cells(exp: Experiment) -> dict[tuple[str, str], list[dict[str, Any]]]:
    cells: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for w, a, s in exp.cells():
        p = exp.cell_dir(w, a, s) / "eval.json"
        if p.exists():
            cells.setdefault((w, a), []).append(json.loads(p.read_text()))
    return cells


def _nanmean(values: list[float]) -> float:
    v = [x for x in values if x is not None and not (isinstance(x, float) and math.isnan(x))]
    return float(np.mean(v)) if v else float("nan")


def report(exp: Experiment) -> dict[str, Any]:
    """Tables and figures from the finished cells (see the module docstring)."""
    from econav.firmware_sim.worldgen import make_world
    from econav.training.oracle import plan
    from econav.training.tracker import driven_minimum

    cells = _done_cells(exp)
    tables: dict[str, Any] = {}
    lines = [f"# {exp.name}: paper Tables 3-5 analogue", ""]
    lines.append(
        f"{exp.steps:,} env steps per cell, seeds {list(exp.seeds)}, {exp.eval_episodes} greedy evaluation "
        "episodes per cell from the default start. Energy and path length: mean over the successful "
        "episodes, then over seeds. Improvement = (E_algo - E_AD) / E_algo. Oracle rows: the grid "
        'routes\' own ECEM energy; "driven": the cheapest drive of the minimum-energy route in the '
        "env by a pure-pursuit tracker that reads the true pose (training/tracker.py)."
    )
    header: tuple[str, ...] = ("algorithm", "seeds", "energy [u]", "path [m]", "success", "collisions")
    header += ("AD-Dueling improvement", "train [min]")
    for w in exp.worlds:
        oracle = plan(make_world(w))
        rows: dict[str, dict[str, Any]] = {}
        for a in exp.algos:
            got = cells.get((w, a), [])
            if got:
                rows[a] = {
                    "seeds": len(got),
                    "energy": _nanmean([c["energy_mean"] for c in got]),
                    "path_length": _nanmean([c["path_length_mean"] for c in got]),
                    "success_rate": float(np.mean([c["success_rate"] for c in got])),
                    "collision_rate": float(np.mean([c["collision_rate"] for c in got])),
                    "train_min": float(np.mean([c["train"]["wall_s"] for c in got]) / 60),
                }
        ad = rows.get("ad-dueling", {}).get("energy", float("nan"))
        for r in rows.values():
            finite = not math.isnan(r["energy"]) and not math.isnan(ad)
            r["ad_improvement_pct"] = (r["energy"] - ad) / r["energy"] * 100 if finite else None
        driven = driven_minimum(w) if exp.driven else None
        tables[w] = {
            "rows": rows,
            "oracle_min_energy": oracle.min_energy.energy,
            "oracle_min_energy_length": oracle.min_energy.length,
            "oracle_shortest_energy": oracle.shortest.energy,
            "oracle_shortest_length": oracle.shortest.length,
        }
        if exp.driven:  # null: no drive of the route arrived
            tables[w]["oracle_min_energy_driven"] = driven[1].energy if driven else None
            tables[w]["oracle_min_energy_driven_length"] = driven[1].path_length if driven else None
        lines += ["", f"## {w}", "", md_row(header), md_row(["---"] * len(header))]
        lines += [algo_row(a, r) for a, r in rows.items()]
        t = tables[w]
        for label, e, length in (
            ("oracle min-energy", t["oracle_min_energy"], t["oracle_min_energy_length"]),
            ("oracle shortest", t["oracle_shortest_energy"], t["oracle_shortest_length"]),
        ):
            lines.append(md_row([label, "-", f"{e:.2f}", f"{length:.2f}", "-", "-", "-", "-"]))
        if driven:
            lines.append(md_row(["oracle min-energy, driven", "-", f"{driven[1].energy:.2f}",
                              f"{driven[1].path_length:.2f}", "-", "-", "-", "-"]))  # fmt: skip
        if rows:  # no figures for a world whose cells have not run
            _fig5(exp, w, cells)
            _fig6(exp, w)
        else:
            lines.append("")
            lines.append(f"No cells of the {w} world have run yet.")
    exp.out.mkdir(parents=True, exist_ok=True)
    (exp.out / "tables.md").write_text("\n".join(lines) + "\n")
    (exp.out / "tables.json").write_text(json_dumps(tables, indent=2))
    return tables


def num(x: float | None) -> str:
    """A mean over successful episodes; "-" where no episode succeeded (NaN here, null in JSON)."""
    return "-" if x is None or math.isnan(x) else f"{x:.2f}"


def algo_row(algo: str, r: dict[str, Any]) -> str:
    """One algorithm's row of a world's table (tables.md, and the README through tools/readme_tables.py)."""
    imp = (
        "-"
        if algo == "ad-dueling" or r["ad_improvement_pct"] is None
        else f"{r['ad_improvement_pct']:+.1f} %"
    )
    row = [algo, r["seeds"], num(r["energy"]), num(r["path_length"]), f"{r['success_rate']:.0%}"]
    return md_row([*row, f"{r['collision_rate']:.0%}", imp, f"{r['train_min']:.1f}"])


def md_row(cells: Any) -> str:
    """One row of a Markdown table (tables.md, and the README's tables through tools/readme_tables.py)."""
    return "| " + " | ".join(str(c) for c in cells) + " |"


COLORS = {"dqn": "#1f77b4", "ddqn": "#ff7f0e", "dueling": "#2ca02c", "attn-dueling": "#9467bd",
          "per-dueling": "#8c564b", "ad-dueling": "#d62728", "ppo": "#e377c2"}  # fmt: skip


def _fig5(exp: Experiment, world: str, cells: dict[tuple[str, str], list[dict[str, Any]]]) -> None:
    from econav.firmware_sim.plot import Overlay, draw_world
    from econav.firmware_sim.worldgen import make_world
    from econav.training.oracle import plan

    w = make_world(world)
    overlays = [Overlay(plan(w).min_energy.points, "oracle", "white", "--")]
    for a in exp.algos:
        got = sorted(cells.get((world, a), []), key=lambda c: c["seed"])
        if got and got[0].get("path"):
            overlays.append(Overlay(np.array(got[0]["path"]), a, COLORS.get(a, "k")))
    draw_world(
        w, exp.out / f"fig5_paths_{world}.png", overlays, f"{world}: greedy paths (seed {exp.seeds[0]})"
    )


def _fig6(exp: Experiment, world: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    grid = np.linspace(0, exp.steps, 101)
    for a in exp.algos:
        curves = []
        for s in exp.seeds:
            p = exp.cell_dir(world, a, s) / METRICS
            if not (p.exists() and (p.parent / "eval.json").exists()):  # done cells, as the tables
                continue
            with p.open(newline="") as f:
                rows = [r for r in csv.DictReader(f)]
            if len(rows) < 2:
                continue
            steps = np.array([float(r["step"]) for r in rows])
            ret = np.array([float(r["return"]) for r in rows])
            k = min(20, len(ret))
            smooth = np.convolve(ret, np.ones(k) / k, mode="valid")
            curves.append(np.interp(grid, steps[k - 1 :], smooth, left=np.nan, right=np.nan))
        if curves and np.isfinite(np.array(curves)).any():
            with warnings.catch_warnings():  # steps no seed reached yet are NaN, and stay so
                warnings.simplefilter("ignore", RuntimeWarning)
                mean = np.nanmean(np.array(curves), axis=0)
            ax.plot(
                grid,
                mean,
                color=COLORS.get(a, "k"),
                label=f"{a} ({len(curves)})",
            )
    ax.set_xlabel("env steps")
    ax.set_ylabel("episode return (20-episode mean)")
    ax.set_title(f"{world}: reward curves (mean over seeds)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(exp.out / f"fig6_rewards_{world}.png", dpi=110)
    plt.close(fig)
