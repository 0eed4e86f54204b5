"""Policy files: the ONNX metadata schema and the onboard policy runtime (onnxruntime only).

A policy file is an ONNX model of the Q-network: input ``state`` float32 [batch, 8] (the Eq 11
state vector, :mod:`econav.controller.state`), output ``q_values`` float32 [batch, 6] (one per action
of :mod:`econav.controller.actions`). Everything the robot needs to use it correctly travels inside the
file as ``metadata_props`` (string key -> JSON value), declared once here in :data:`FIELDS` and
used by the exporter (``export/``), the validator (``econav validate``) and the controller.

| key                        | JSON value                                                      |
|----------------------------|-----------------------------------------------------------------|
| econav.schema              | schema version, an integer (this module: SCHEMA_VERSION)        |
| econav.obs_names           | the state layout, a list of names in input order                |
| econav.obs_spec            | normalisation constants, ObservationSpec fields [m, rad]        |
| econav.action_table        | wheel speeds per action, list of 6 x 4 [rad/s]                  |
| econav.action_units        | "rad/s"                                                         |
| econav.wheel_order         | ["FL", "FR", "RL", "RR"]                                        |
| econav.decision_period_s   | seconds between decisions (protocol.timing.DECISION_DT) [s]     |
| econav.control_hz          | controller loop rate the policy was trained for [Hz]            |
| econav.world               | {kind, seed, start [m], start_yaw [rad], goal [m], goal_radius [m]} |
| econav.goal_conditioned    | false: the Eq 11 state holds no goal, the policy drives one route |
| econav.training            | the training config (DQNConfig fields) and steps trained        |
| econav.version             | econav version that exported it                                 |
| econav.content_hash        | "sha256:<hex>" of the serialized graph (weights included)       |

The content hash covers the bytes of the ModelProto ``graph`` field exactly as stored in the
file, so any change to the network or its weights after export is caught without the ``onnx``
package: :func:`graph_digest` walks the protobuf wire format of the top-level message.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from econav.controller.actions import ACTION_TABLE, N_ACTIONS, WHEEL_ORDER
from econav.controller.state import OBS_NAMES, OBS_SIZE, ObservationSpec
from econav.errors import PolicyError
from econav.protocol.timing import CONTROL_HZ, DECISION_DT

SCHEMA_VERSION: Final[int] = 1
INPUT_NAME: Final[str] = "state"
OUTPUT_NAME: Final[str] = "q_values"
OPSET: Final[int] = 17
"""The one opset policies are exported with (onnxruntime >= 1.12 runs it on CPU)."""
ACTION_UNITS: Final[str] = "rad/s"
PREFIX: Final[str] = "econav."
FIELDS: Final[tuple[str, ...]] = (
    "schema",
    "obs_names",
    "obs_spec",
    "action_table",
    "action_units",
    "wheel_order",
    "decision_period_s",
    "control_hz",
    "world",
    "goal_conditioned",
    "training",
    "version",
    "content_hash",
)
WORLD_KEYS: Final[tuple[str, ...]] = ("kind", "seed", "start", "start_yaw", "goal", "goal_radius")


@dataclass(frozen=True)
class PolicyWorld:
    """The world and route a policy was trained on."""

    kind: str
    seed: int
    start: tuple[float, float]
    """Default start [m]."""
    start_yaw: float
    """Default start heading [rad]."""
    goal: tuple[float, float]
    """Goal [m]."""
    goal_radius: float
    """Planar distance that counts as reached [m]."""


@dataclass(frozen=True)
class PolicyMetadata:
    """The decoded ``econav.*`` metadata of a policy file (see the module docstring)."""

    schema: int
    obs_names: tuple[str, ...]
    obs_spec: ObservationSpec
    action_table: tuple[tuple[float, ...], ...]
    action_units: str
    wheel_order: tuple[str, ...]
    decision_period_s: float
    control_hz: float
    world: PolicyWorld
    goal_conditioned: bool
    training: dict[str, Any]
    version: str
    content_hash: str

    def to_props(self) -> dict[str, str]:
        """metadata_props entries: key -> JSON text."""
        values: dict[str, Any] = {
            "schema": self.schema,
            "obs_names": list(self.obs_names),
            "obs_spec": {f.name: getattr(self.obs_spec, f.name) for f in fields(ObservationSpec)},
            "action_table": [list(row) for row in self.action_table],
            "action_units": self.action_units,
            "wheel_order": list(self.wheel_order),
            "decision_period_s": self.decision_period_s,
            "control_hz": self.control_hz,
            "world": {k: getattr(self.world, k) for k in WORLD_KEYS},
            "goal_conditioned": self.goal_conditioned,
            "training": self.training,
            "version": self.version,
            "content_hash": self.content_hash,
        }
        return {PREFIX + k: json.dumps(values[k], sort_keys=True) for k in FIELDS}


def current_metadata(
    world: PolicyWorld, obs_spec: ObservationSpec, training: dict[str, Any], version: str
) -> PolicyMetadata:
    """Metadata for a policy exported by this econav (content_hash filled in by the exporter)."""
    return PolicyMetadata(
        schema=SCHEMA_VERSION,
        obs_names=OBS_NAMES,
        obs_spec=obs_spec,
        action_table=tuple(tuple(float(v) for v in row) for row in ACTION_TABLE),
        action_units=ACTION_UNITS,
        wheel_order=WHEEL_ORDER,
        decision_period_s=DECISION_DT,
        control_hz=float(CONTROL_HZ),
        world=world,
        goal_conditioned=False,
        training=training,
        version=version,
        content_hash="",
    )


def parse_metadata(props: dict[str, str]) -> PolicyMetadata:
    """Decode and type-check the ``econav.*`` entries; PolicyError names the field at fault."""
    raw: dict[str, Any] = {}
    for name in FIELDS:
        key = PREFIX + name
        if key not in props:
            raise PolicyError(
                f"metadata field {key} is missing (not an econav policy, or exported by an older one)"
            )
        try:
            raw[name] = json.loads(props[key])
        except json.JSONDecodeError as e:
            raise PolicyError(f"metadata field {key} is not valid JSON ({e})") from None
    if raw["schema"] != SCHEMA_VERSION:
        raise PolicyError(
            f"metadata field econav.schema is {raw['schema']!r}; this econav reads {SCHEMA_VERSION}"
        )
    try:
        spec_fields = {f.name for f in fields(ObservationSpec)}
        if not isinstance(raw["obs_spec"], dict) or set(raw["obs_spec"]) != spec_fields:
            raise PolicyError(
                f"metadata field econav.obs_spec must have exactly the keys {sorted(spec_fields)}"
            )
        spec = ObservationSpec(**{k: float(v) for k, v in raw["obs_spec"].items()})
        w = raw["world"]
        if not isinstance(w, dict) or set(w) != set(WORLD_KEYS):
            raise PolicyError(f"metadata field econav.world must have exactly the keys {list(WORLD_KEYS)}")
        world = PolicyWorld(
            kind=str(w["kind"]),
            seed=int(w["seed"]),
            start=(float(w["start"][0]), float(w["start"][1])),
            start_yaw=float(w["start_yaw"]),
            goal=(float(w["goal"][0]), float(w["goal"][1])),
            goal_radius=float(w["goal_radius"]),
        )
        return PolicyMetadata(
            schema=int(raw["schema"]),
            obs_names=tuple(str(n) for n in raw["obs_names"]),
            obs_spec=spec,
            action_table=tuple(tuple(float(v) for v in row) for row in raw["action_table"]),
            action_units=str(raw["action_units"]),
            wheel_order=tuple(str(n) for n in raw["wheel_order"]),
            decision_period_s=float(raw["decision_period_s"]),
            control_hz=float(raw["control_hz"]),
            world=world,
            goal_conditioned=bool(raw["goal_conditioned"]),
            training=dict(raw["training"]),
            version=str(raw["version"]),
            content_hash=str(raw["content_hash"]),
        )
    except PolicyError:
        raise
    except (TypeError, ValueError, KeyError, IndexError) as e:
        raise PolicyError(f"policy metadata is malformed ({type(e).__name__}: {e})") from None


def check_metadata(meta: PolicyMetadata) -> None:
    """Refuse metadata this econav cannot drive with; the message names the field."""
    if meta.obs_names != OBS_NAMES:
        raise PolicyError(
            f"metadata field econav.obs_names is {list(meta.obs_names)}; this econav builds the state "
            f"{list(OBS_NAMES)}"
        )
    table = np.asarray(meta.action_table, dtype=np.float64)
    if table.shape != ACTION_TABLE.shape:
        raise PolicyError(
            f"metadata field econav.action_table has shape {table.shape}; this econav has "
            f"{ACTION_TABLE.shape} ({N_ACTIONS} actions x 4 wheels)"
        )
    if not np.allclose(table, ACTION_TABLE, rtol=0.0, atol=1e-9):
        raise PolicyError("metadata field econav.action_table differs from this econav's action table")
    if meta.action_units != ACTION_UNITS:
        raise PolicyError(
            f"metadata field econav.action_units is {meta.action_units!r}; expected {ACTION_UNITS!r}"
        )
    if meta.wheel_order != WHEEL_ORDER:
        raise PolicyError(
            f"metadata field econav.wheel_order is {list(meta.wheel_order)}; expected {list(WHEEL_ORDER)}"
        )
    if not math.isclose(meta.decision_period_s, DECISION_DT, rel_tol=0, abs_tol=1e-9):
        raise PolicyError(
            f"metadata field econav.decision_period_s is {meta.decision_period_s} s; this econav decides "
            f"every {DECISION_DT} s"
        )
    if not math.isclose(meta.control_hz, CONTROL_HZ, rel_tol=0, abs_tol=1e-9):
        raise PolicyError(
            f"metadata field econav.control_hz is {meta.control_hz}; this econav runs at {CONTROL_HZ} Hz"
        )
    spec = meta.obs_spec
    if not (
        spec.size_x > 0 and spec.size_y > 0 and spec.dist_scale > 0 and spec.range_max > spec.range_min > 0
    ):
        raise PolicyError(f"metadata field econav.obs_spec has non-positive scales: {spec}")
    if not meta.content_hash.startswith("sha256:"):
        raise PolicyError("metadata field econav.content_hash is not a sha256 digest")


# ---- protobuf wire format: just enough to find ModelProto.graph (field 7) -------------------
_GRAPH_FIELD: Final[int] = 7


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    value, shift = 0, 0
    while True:
        if i >= len(buf) or shift > 63:
            raise PolicyError("not an ONNX model (truncated or corrupt protobuf)", "file")
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if not b & 0x80:
            return value, i
        shift += 7


def graph_digest(model_bytes: bytes) -> str:
    """ "sha256:<hex>" of the serialized graph field of an ONNX ModelProto.

    Raises:
        PolicyError: the bytes are not a well-formed protobuf message with exactly one graph.
    """
    i, found = 0, None
    while i < len(model_bytes):
        key, i = _varint(model_bytes, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            _, i = _varint(model_bytes, i)
        elif wire == 1:
            i += 8
        elif wire == 5:
            i += 4
        elif wire == 2:
            length, i = _varint(model_bytes, i)
            if i + length > len(model_bytes):
                raise PolicyError(
                    "not an ONNX model (truncated: a field runs past the end of the file)", "file"
                )
            if number == _GRAPH_FIELD:
                if found is not None:
                    raise PolicyError("not an ONNX model (two graphs)", "file")
                found = model_bytes[i : i + length]
            i += length
        else:
            raise PolicyError(f"not an ONNX model (protobuf wire type {wire} at byte {i})", "file")
        if i > len(model_bytes):
            raise PolicyError("not an ONNX model (truncated protobuf)", "file")
    if found is None:
        raise PolicyError("not an ONNX model (no graph)", "file")
    return "sha256:" + hashlib.sha256(found).hexdigest()


# ---- the onboard runtime ---------------------------------------------------------------------
class OnnxPolicy:
    """A validated policy file run by onnxruntime on the CPU, one state at a time.

    Loading checks, in order: the file can be read and parsed; the graph hash matches
    ``econav.content_hash``; the metadata matches this econav (:func:`check_metadata`); the
    model has one float32 input ``state`` [N, 8] and one float32 output ``q_values`` [N, 6];
    and a probe state gives finite Q-values. Any failure raises PolicyError naming it.
    """

    def __init__(self, path: str | Path, threads: int = 1) -> None:
        import onnxruntime as ort

        self.path = Path(path)
        try:
            data = self.path.read_bytes()
        except OSError as e:
            raise PolicyError(f"{path}: cannot read policy file ({e.strerror or e})", "file") from None
        if not data:
            raise PolicyError(f"{path}: empty policy file", "file")
        try:
            digest = graph_digest(data)
        except PolicyError as e:
            raise PolicyError(f"{path}: {e}", e.check) from None
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(data, opts, providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own exception types for bad models
            raise PolicyError(
                f"{path}: onnxruntime cannot load it ({type(e).__name__}: {e})", "ops"
            ) from None
        props = dict(self.session.get_modelmeta().custom_metadata_map)
        try:
            self.metadata = parse_metadata(props)
            check_metadata(self.metadata)
        except PolicyError as e:
            raise PolicyError(f"{path}: {e}", e.check) from None
        if self.metadata.content_hash != digest:
            raise PolicyError(
                f"{path}: metadata field econav.content_hash does not match the graph "
                f"(weights or graph changed after export)"
            )
        try:
            check_signature(self.session)
        except PolicyError as e:
            raise PolicyError(f"{path}: {e}", e.check) from None
        q = self.q_values(np.full(OBS_SIZE, 0.5, np.float32))
        if not np.all(np.isfinite(q)):
            raise PolicyError(f"{path}: the network returns non-finite Q-values", "signature")

    def q_values(self, state: NDArray[np.float32]) -> NDArray[np.float32]:
        """Q-values (6,) of one state vector (8,)."""
        x = np.ascontiguousarray(state, dtype=np.float32).reshape(1, OBS_SIZE)
        q: NDArray[np.float32] = self.session.run([OUTPUT_NAME], {INPUT_NAME: x})[0][0]
        return q

    def act(self, state: NDArray[np.float32]) -> tuple[int, NDArray[np.float32]]:
        """The greedy action and the Q-values of one state."""
        q = self.q_values(state)
        return int(np.argmax(q)), q


def check_signature(session: Any) -> None:
    """One float32 input ``state`` [N, 8] and one float32 output ``q_values`` [N, 6]."""
    inputs, outputs = session.get_inputs(), session.get_outputs()
    if len(inputs) != 1 or inputs[0].name != INPUT_NAME:
        raise PolicyError(
            f"model inputs are {[i.name for i in inputs]}; expected one named {INPUT_NAME!r}", "signature"
        )
    if len(outputs) != 1 or outputs[0].name != OUTPUT_NAME:
        raise PolicyError(
            f"model outputs are {[o.name for o in outputs]}; expected one named {OUTPUT_NAME!r}", "signature"
        )
    for what, arg, size in (("input", inputs[0], OBS_SIZE), ("output", outputs[0], N_ACTIONS)):
        if arg.type != "tensor(float)":
            raise PolicyError(
                f"model {what} {arg.name!r} has type {arg.type}; expected tensor(float)", "signature"
            )
        shape = list(arg.shape)
        if len(shape) != 2 or shape[1] != size:
            raise PolicyError(
                f"model {what} {arg.name!r} has shape {shape}; expected [batch, {size}]", "signature"
            )
