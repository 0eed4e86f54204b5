"""torch checkpoint -> ONNX policy file with the metadata of :mod:`econav.controller.policy`.

The graph is traced with torch's TorchScript exporter at the fixed opset
:data:`econav.controller.policy.OPSET`, with a dynamic batch axis, and checked by ``onnx.checker``
(full check, with shape inference). The metadata goes in ``metadata_props``; its
``econav.content_hash`` is the SHA-256 of the serialized graph, so validation can tell an
exported file from one whose weights were changed afterwards.
"""

from __future__ import annotations

import io
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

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
    current_metadata,
    graph_digest,
    parse_metadata,
)
from econav.controller.state import OBS_SIZE
from econav.training.agent import DQNConfig
from econav.training.checkpoint import load_checkpoint, policy_from_checkpoint
from econav.training.env import EconavEnv, EnvConfig


@dataclass(frozen=True)
class ExportResult:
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


def to_onnx_bytes(net: torch.nn.Module) -> bytes:
    """The network as ONNX bytes (no metadata), batch axis dynamic."""
    net.eval()
    dummy = torch.full((1, OBS_SIZE), 0.5)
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


def export_checkpoint(checkpoint: str | Path, out: str | Path) -> ExportResult:
    """Export a checkpoint's online Q-network to ``out`` (written atomically).

    Raises:
        econav.errors.CheckpointError: the checkpoint is unreadable.
        onnx.checker.ValidationError: the exported graph fails the checker (a bug).
    """
    payload = load_checkpoint(checkpoint)
    cfg, net = policy_from_checkpoint(checkpoint)
    # a training checkpoint keeps its step in "state", a best.pt (in-training evaluation) at the top
    meta = metadata_for(cfg, int(payload.get("state", {}).get("step", payload.get("step", 0))))
    data = attach_metadata(
        to_onnx_bytes(net), meta, f"econav {cfg.algo} Q-network for the {cfg.world} world (seed {cfg.seed})"
    )
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(out.suffix + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(out)
    return ExportResult(out, parse_metadata(_props(data)), len(data))


def attach_metadata(onnx_bytes: bytes, meta: PolicyMetadata, doc: str = "") -> bytes:
    """The model with ``meta`` (content hash set to its graph's digest) in metadata_props, checked."""
    model = onnx.load_from_string(onnx_bytes)
    model.producer_name = "econav"
    model.producer_version = __version__
    model.doc_string = doc
    digest = graph_digest(model.SerializeToString())
    meta = replace(meta, content_hash=digest)
    del model.metadata_props[:]
    for key, value in meta.to_props().items():
        model.metadata_props.add(key=key, value=value)
    onnx.checker.check_model(model, full_check=True)
    data: bytes = model.SerializeToString()
    if graph_digest(data) != digest:  # the graph must serialize to the same bytes again
        raise RuntimeError("graph serialization is not stable; cannot fix the content hash")
    return data


def _props(data: bytes) -> dict[str, str]:
    return {p.key: p.value for p in onnx.load_from_string(data).metadata_props}


def torch_q_values(net: torch.nn.Module, states: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        q: np.ndarray = net(torch.from_numpy(np.asarray(states, np.float32))).numpy()
        return q
