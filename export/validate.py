"""``econav validate``: is a policy file one the onboard controller can trust?

Checks, each reported with its own name and message:

1. ``file``       it reads and parses as an ONNX ModelProto;
2. ``checker``    ``onnx.checker`` (full check) passes;
3. ``opset``      the default domain's opset is :data:`econav.controller.policy.OPSET`, no other domain;
4. ``ops``        every operator is one onnxruntime's CPU provider runs (a CPU session opens);
5. ``metadata``   the schema is this econav's; the content hash matches the graph and every
                  ``econav.*`` field (a field changed, added or removed after export is named);
                  the fields parse and match this econav (state layout, action table, control
                  period);
6. ``signature``  input ``state`` float32 [N, 8], output ``q_values`` float32 [N, 6]; with a
                  trusted key, an Ed25519 signature of the content hash by that key;

and with a checkpoint:

7. ``checkpoint`` the metadata's training config is the checkpoint's;
8. ``q_values``   onnxruntime vs torch on ``states`` states drawn uniformly over the observation
                  box [0, 1]^8: max abs error <= Q_TOLERANCE * max(1, max |Q|) and argmax
                  agreement 100 %;
9. ``closed_loop`` ``episodes`` episodes in the training env, both networks deciding every
                  step: identical actions throughout.

Finally the batch-1 onnxruntime latency (median, p99) is measured on one thread.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np
import onnx

from econav.controller.policy import FIELDS, OPSET, OnnxPolicy, PolicyMetadata
from econav.errors import PolicyError

Q_TOLERANCE: Final[float] = 1e-5
"""Largest accepted |Q_onnx - Q_torch| per unit of Q scale: the limit is Q_TOLERANCE * max(1,
max |Q|). Float32 round-off grows with the values: on the shipped desert policy (|Q| up to 8.8)
torch float32 and torch float64 already differ by 1.07e-5, and onnxruntime and torch float32
by 2.07e-5 at every graph optimisation level; a fixed 1e-5 would fail a correct export."""


@dataclass
class Check:
    name: str
    ok: bool
    detail: str


@dataclass
class ValidationReport:
    path: str
    checks: list[Check] = field(default_factory=list)
    latency_us: dict[str, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return bool(self.checks) and all(c.ok for c in self.checks)

    def add(self, name: str, ok: bool, detail: str) -> bool:
        self.checks.append(Check(name, ok, detail))
        return ok

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "ok": self.ok,
            "checks": [asdict(c) for c in self.checks],
            "latency_us": self.latency_us,
        }


def validate(
    path: str | Path,
    checkpoint: str | Path | None = None,
    states: int = 10_000,
    episodes: int = 2,
    seed: int = 0,
    latency_runs: int = 2_000,
    trusted_key: str | Path | bytes | None = None,
) -> ValidationReport:
    """Run the checks of the module docstring; stops at the first failure that makes the rest moot.

    ``trusted_key`` (an Ed25519 public key's PEM file or PEM bytes) makes a file unsigned or
    signed by another key fail the ``signature`` check.
    """
    report = ValidationReport(str(path))
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        report.add("file", False, f"cannot read {path}: {e.strerror or e}")
        return report
    try:
        model = onnx.load_from_string(data)
        if not model.HasField("graph") or not model.graph.node:
            raise ValueError("no graph")
    except Exception as e:  # protobuf raises DecodeError, RuntimeWarning-backed errors, ...
        report.add("file", False, f"not an ONNX model ({type(e).__name__}: {e}); truncated or corrupt?")
        return report
    report.add("file", True, f"{len(data)} bytes, {len(model.graph.node)} nodes")
    try:
        onnx.checker.check_model(model, full_check=True)
        report.add("checker", True, "onnx.checker full check passed")
    except Exception as e:
        report.add("checker", False, f"onnx.checker: {e}")
        return report
    opsets = {o.domain: o.version for o in model.opset_import}
    if opsets != {"": OPSET}:
        report.add("opset", False, f"opset imports are {opsets}; expected only the default domain at {OPSET}")
    else:
        report.add("opset", True, f"default domain, opset {OPSET}")
    ops = sorted({n.op_type for n in model.graph.node})
    try:
        policy = OnnxPolicy(path, trusted_key=trusted_key)
    except PolicyError as e:
        report.add(e.check, False, str(e))
        return report
    report.add("ops", True, f"onnxruntime CPU runs all of {', '.join(ops)}")
    meta = policy.metadata
    signed = ""
    if meta.signer and policy.verified_signer is None:
        signed = f"; signed by {meta.signer[:19]}..., not checked (no trusted key)"
    report.add(
        "metadata",
        True,
        f"schema {meta.schema}, {_describe_world(meta)}, "
        f"decision {meta.decision_period_s} s, econav {meta.version}, content hash (graph, header, "
        f"{len(FIELDS)} fields) {meta.content_hash[:19]}...{signed}",
    )
    io = f"state float32 [batch, {policy.obs_size}] -> q_values float32 [batch, 6]"
    if policy.verified_signer is not None:
        io += f"; Ed25519-signed by the trusted key {policy.verified_signer[:19]}..."
    report.add("signature", True, io)
    if checkpoint is not None:
        _check_against_checkpoint(report, policy, checkpoint, states, episodes, seed)
    report.latency_us = onnx_latency_us(policy, latency_runs)
    return report


def _check_against_checkpoint(
    report: ValidationReport,
    policy: OnnxPolicy,
    checkpoint: str | Path,
    states: int,
    episodes: int,
    seed: int,
) -> None:
    from econav.errors import CheckpointError
    from econav.export.onnx_export import torch_q_values
    from econav.training.agent import greedy_action
    from econav.training.checkpoint import load_checkpoint, policy_from_checkpoint
    from econav.training.env import EconavEnv, EnvConfig
    from econav.training.goal_dqn import GOAL_CONFIG

    try:
        cfg, net = policy_from_checkpoint(checkpoint)
        goal_config = load_checkpoint(checkpoint).get(GOAL_CONFIG)
    except CheckpointError as e:
        report.add("checkpoint", False, str(e))
        return
    trained = policy.metadata.training.get("config")
    # as JSON has it (tuples as lists): the metadata went through JSON
    run_config = cfg.to_dict() if goal_config is None else json.loads(json.dumps(goal_config))
    if trained != run_config:
        diff = sorted(
            k for k in run_config if not isinstance(trained, dict) or trained.get(k) != run_config[k]
        )
        report.add(
            "checkpoint",
            False,
            f"the policy was exported from another run (config differs in: {', '.join(diff)})",
        )
        return
    where = "goal-conditioned" if goal_config is not None else f"world {cfg.world}"
    report.add("checkpoint", True, f"{cfg.algo}, {where}, seed {cfg.seed}")
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.0, 1.0, (states, policy.obs_size)).astype(np.float32)
    q_torch = torch_q_values(net, x)
    q_onnx = policy.session.run(None, {"state": x})[0]
    err = float(np.max(np.abs(q_onnx - q_torch)))
    limit = Q_TOLERANCE * max(1.0, float(np.max(np.abs(q_torch))))
    agree = float(np.mean(q_onnx.argmax(1) == q_torch.argmax(1)))
    report.add(
        "q_values",
        err <= limit and agree == 1.0,
        f"{states} states: max |dQ| {err:.2e} (limit {Q_TOLERANCE:.0e} x max|Q| = {limit:.1e}), "
        f"argmax agreement {agree:.2%}",
    )
    if episodes <= 0:
        return
    env: Any
    if goal_config is not None:  # the first training world's pairs: the route's env, as trained
        from econav.training.goal_dqn import GoalTrainConfig
        from econav.training.goal_env import GoalEnv
        from econav.training.goal_pairs import bank, train_worlds

        gc = GoalTrainConfig(**goal_config)
        world = train_worlds(gc.kinds, 1)[0]
        env = GoalEnv({world: bank([world], gc.pairs_per_world, gc.bank_cache)[world]})
    else:
        env = EconavEnv(cfg.world, cfg.world_seed, config=EnvConfig(**cfg.env).without_training_aids())
    compared, mismatch = 0, None
    try:
        for episode in range(episodes):
            obs, _ = env.reset(seed=seed + episode)
            done = False
            while not done:
                a_torch, (a_onnx, _) = greedy_action(net, obs), policy.act(obs)
                compared += 1
                if a_torch != a_onnx:
                    mismatch = (episode, compared, a_torch, a_onnx)
                    break
                obs, _, terminated, truncated, _ = env.step(a_torch)
                done = terminated or truncated
            if mismatch:
                break
    finally:
        env.close()
    if mismatch:
        ep, n, a, b = mismatch
        report.add("closed_loop", False, f"episode {ep}, decision {n}: torch chose {a}, onnxruntime {b}")
    else:
        report.add("closed_loop", True, f"{episodes} episodes, {compared} decisions, identical actions")


def onnx_latency_us(policy: OnnxPolicy, runs: int = 2_000, warmup: int = 200) -> dict[str, float]:
    """Batch-1 inference latency of the policy's session [us]: median, p99."""
    x = np.full(policy.obs_size, 0.5, np.float32)
    for _ in range(warmup):
        policy.q_values(x)
    t = np.empty(runs)
    for i in range(runs):
        t0 = time.perf_counter()
        policy.q_values(x)
        t[i] = time.perf_counter() - t0
    return {"median": float(np.median(t) * 1e6), "p99": float(np.percentile(t, 99) * 1e6)}


def _describe_world(meta: PolicyMetadata) -> str:
    if meta.world is None:
        return f"goal-conditioned (any goal on a map; state of {len(meta.obs_names)}: Eq 11, goal, route)"
    w = meta.world
    return f"world {w.kind} (seed {w.seed}), goal {w.goal}"
