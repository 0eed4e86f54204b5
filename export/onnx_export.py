"""torch checkpoint -> ONNX policy file with the metadata of :mod:`econav.controller.policy`.

The graph is traced with torch's TorchScript exporter at the fixed opset
:data:`econav.controller.policy.OPSET`, with a dynamic batch axis, and checked by ``onnx.checker``
(full check, with shape inference). The metadata goes in ``metadata_props``, stamped with the
manifest and content hash of :func:`econav.controller.policy.stamp` (covering the graph and
every field), so validation can tell an exported file from one whose weights or metadata were
changed afterwards; with a signing key the content hash is also signed (Ed25519,
:mod:`econav.export.signing`).
"""

from __future__ import annotations

import io
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import onnx
import torch

from econav import __version__
from econav.controller.policy import (
    INPUT_NAME,
    OPSET,
    OUTPUT_NAME,
    PolicyMetadata,
    PolicyWorld,
    check_integrity,
    current_metadata,
    parse_metadata,
    read_model,
    stamp,
)
from econav.controller.route import GOAL_OBS_SIZE
from econav.controller.state import DEFAULT_SPEC, OBS_SIZE
from econav.training.agent import DQNConfig
from econav.training.checkpoint import load_checkpoint, policy_from_checkpoint
from econav.training.env import EconavEnv, EnvConfig
from econav.training.goal_dqn import GOAL_CONFIG

if TYPE_CHECKING:
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey


@dataclass(frozen=True)
class ExportResult:
    """A written policy file: where, its decoded metadata, its size."""

    path: Path
    metadata: PolicyMetadata
    size_bytes: int


def metadata_for(cfg: DQNConfig, steps: int) -> PolicyMetadata:
    """The metadata of a policy trained with ``cfg`` (content hash still empty)."""
    env = EconavEnv(cfg.world, cfg.world_seed, config=EnvConfig(**cfg.env).without_training_aids())
    try:
        w = env.world
        world = PolicyWorld(
            kind=w.kind,
            seed=w.seed,
            start=(float(w.start[0]), float(w.start[1])),
            start_yaw=float(w.start_yaw),
            goal=(float(w.goal[0]), float(w.goal[1])),
            goal_radius=env.config.goal_radius,
        )
        spec = env.obs_spec
    finally:
        env.close()
    return current_metadata(world, spec, {"config": cfg.to_dict(), "steps": steps}, __version__)


def goal_metadata_for(goal_config: dict[str, Any], steps: int) -> PolicyMetadata:
    """The metadata of a goal-conditioned policy trained with ``goal_config`` (GoalTrainConfig
    fields): no world; the spec's area fields are the default's and the controller replaces them
    by its map's area (:func:`econav.controller.state.area_spec`), as the training env did."""
    return current_metadata(None, DEFAULT_SPEC, {"config": goal_config, "steps": steps}, __version__)


def to_onnx_bytes(net: torch.nn.Module, obs_size: int = OBS_SIZE) -> bytes:
    """The network as ONNX bytes (no metadata), batch axis dynamic."""
    net.eval()
    dummy = torch.full((1, obs_size), 0.5)
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice
        torch.onnx.export(
            net,
            (dummy,),
            buf,  # type: ignore[arg-type]  # torch.onnx.export writes to a file object too
            input_names=[INPUT_NAME],
            output_names=[OUTPUT_NAME],
            dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}},
            opset_version=OPSET,
            dynamo=False,
            do_constant_folding=True,
        )
    return buf.getvalue()


def export_checkpoint(
    checkpoint: str | Path, out: str | Path, sign_key: str | Path | Ed25519PrivateKey | None = None
) -> ExportResult:
    """Export a checkpoint's online Q-network to ``out`` (written atomically), signed with
    ``sign_key`` (an Ed25519 private key or its PEM file) when given.

    Raises:
        econav.errors.CheckpointError: the checkpoint is unreadable.
        econav.errors.PolicyError: the signing key is unreadable or not Ed25519.
        onnx.checker.ValidationError: the exported graph fails the checker (a bug).
    """
    payload = load_checkpoint(checkpoint)
    cfg, net = policy_from_checkpoint(checkpoint)
    # a training checkpoint keeps its step in "state", a best.pt (in-training evaluation) at the top
    steps = int(payload.get("state", {}).get("step", payload.get("step", 0)))
    if GOAL_CONFIG in payload:
        meta = goal_metadata_for(payload[GOAL_CONFIG], steps)
        doc = f"econav goal-conditioned {cfg.algo} Q-network (seed {cfg.seed})"
        data = attach_metadata(to_onnx_bytes(net, GOAL_OBS_SIZE), meta, doc, sign_key)
        return write_policy(data, out)
    meta = metadata_for(cfg, steps)
    doc = f"econav {cfg.algo} Q-network for the {cfg.world} world (seed {cfg.seed})"
    data = attach_metadata(to_onnx_bytes(net), meta, doc, sign_key)
    return write_policy(data, out)


def write_policy(data: bytes, out: str | Path) -> ExportResult:
    """Write a stamped policy file's bytes to ``out`` atomically (a temporary file, renamed)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(out.suffix + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(out)
    return ExportResult(out, parse_metadata(read_model(data)[1]), len(data))


def attach_metadata(
    onnx_bytes: bytes,
    meta: PolicyMetadata,
    doc: str = "",
    sign_key: str | Path | Ed25519PrivateKey | None = None,
) -> bytes:
    """The model with ``meta``'s fields, stamped with their manifest and content hash (and
    signed with ``sign_key`` when given), in metadata_props, checked by onnx.checker."""
    model = onnx.load_from_string(onnx_bytes)
    model.producer_name = "econav"
    model.producer_version = __version__
    model.doc_string = doc
    return set_metadata_props(model, meta.to_props(), sign_key)


def set_metadata_props(
    model: onnx.ModelProto,
    fields: dict[str, str],
    sign_key: str | Path | Ed25519PrivateKey | None = None,
    signature: dict[str, str] | None = None,
) -> bytes:
    """The model's bytes with its metadata_props replaced by ``fields`` (the hashed fields, their
    stored text) stamped for its graph, plus a new signature with ``sign_key`` or the given
    ``signature`` entries (a signature of the same content hash); onnx.checker runs on it and
    the graph must serialize to the bytes that were hashed."""
    digests = read_model(model.SerializeToString())[0]
    props = stamp(fields, digests)
    if sign_key is not None:
        from econav.export.signing import sign_props

        props.update(sign_props(props, sign_key))
    elif signature:
        props.update(signature)
    del model.metadata_props[:]
    for key, value in props.items():
        model.metadata_props.add(key=key, value=value)
    onnx.checker.check_model(model, full_check=True)
    data: bytes = model.SerializeToString()
    written, stored = read_model(data)
    if written != digests:  # the graph and header must serialize to the same bytes again
        raise RuntimeError("model serialization is not stable; cannot fix the content hash")
    check_integrity(written, stored)
    return data


def torch_q_values(net: torch.nn.Module, states: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        q: np.ndarray = net(torch.from_numpy(np.asarray(states, np.float32))).numpy()
        return q
