"""The metadata schema of a policy file: the fields, their types and ranges, and the checks
that a file's fields fit this econav (see :mod:`econav.controller.policy`)."""

from __future__ import annotations

import base64
import binascii
import json
import math
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any, Final

import numpy as np

from econav.controller.actions import ACTION_TABLE, N_ACTIONS, WHEEL_ORDER
from econav.controller.route import GOAL_OBS_NAMES
from econav.controller.state import OBS_NAMES, ObservationSpec
from econav.errors import PolicyError
from econav.protocol.timing import CONTROL_HZ, DECISION_DT

if TYPE_CHECKING:
    pass


SCHEMA_VERSION: Final[int] = 2
"""2: the content hash covers the graph, the model header and every metadata field; 1: the graph only."""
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
)
"""The fields the controller reads, each covered by the content hash."""
DIGESTS: Final[str] = "digests"
CONTENT_HASH: Final[str] = "content_hash"
SIGNATURE: Final[str] = "signature"
SIGNER: Final[str] = "signer"
UNHASHED: Final[tuple[str, ...]] = (DIGESTS, CONTENT_HASH, SIGNATURE, SIGNER)
"""The fields outside the content hash: the hash itself and its manifest, and the signature."""
GRAPH_KEY: Final[str] = "graph"
"""The graph's key in the manifest (no metadata key is: they all start with PREFIX)."""
HEADER_KEY: Final[str] = "header"
"""The key in the manifest of the model's other fields (ir_version, opset_import, ...)."""
SIGNATURE_ALGORITHM: Final[str] = "ed25519"
SIGNED_PREFIX: Final[bytes] = b"econav policy content hash\x00"
"""What an Ed25519 signature signs: this prefix, then the content hash's ASCII text."""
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
    world: PolicyWorld | None
    """The world and route a fixed-goal policy drives; None for a goal-conditioned one."""
    goal_conditioned: bool
    training: dict[str, Any]
    version: str
    content_hash: str
    """"sha256:<hex>", the content hash (empty before the exporter stamps the file)."""
    signer: str | None = None
    """Fingerprint of the key that signed the file (unverified here), None when unsigned."""

    def to_props(self) -> dict[str, str]:
        """The hashed metadata_props entries (:data:`FIELDS`): key -> JSON text."""
        values: dict[str, Any] = {
            "schema": self.schema,
            "obs_names": list(self.obs_names),
            "obs_spec": {f.name: getattr(self.obs_spec, f.name) for f in fields(ObservationSpec)},
            "action_table": [list(row) for row in self.action_table],
            "action_units": self.action_units,
            "wheel_order": list(self.wheel_order),
            "decision_period_s": self.decision_period_s,
            "control_hz": self.control_hz,
            "world": None if self.world is None else {k: getattr(self.world, k) for k in WORLD_KEYS},
            "goal_conditioned": self.goal_conditioned,
            "training": self.training,
            "version": self.version,
        }
        return {PREFIX + k: json.dumps(values[k], sort_keys=True) for k in FIELDS}


def current_metadata(
    world: PolicyWorld | None, obs_spec: ObservationSpec, training: dict[str, Any], version: str
) -> PolicyMetadata:
    """Metadata for a policy exported by this econav (content_hash filled in by the exporter): a
    fixed-goal policy of the paper for a ``world``, a goal-conditioned one for None (its state is
    :data:`econav.controller.route.GOAL_OBS_NAMES`, positions normalised by the map's area)."""
    return PolicyMetadata(
        schema=SCHEMA_VERSION,
        obs_names=OBS_NAMES if world is not None else GOAL_OBS_NAMES,
        obs_spec=obs_spec,
        action_table=tuple(tuple(float(v) for v in row) for row in ACTION_TABLE),
        action_units=ACTION_UNITS,
        wheel_order=WHEEL_ORDER,
        decision_period_s=DECISION_DT,
        control_hz=float(CONTROL_HZ),
        world=world,
        goal_conditioned=world is None,
        training=training,
        version=version,
        content_hash="",
    )


def check_schema(props: dict[str, str]) -> None:
    """Refuse a file of another schema before anything else is read from it: the schema says how
    the rest is hashed and decoded."""
    key = PREFIX + "schema"
    if key not in props:
        raise PolicyError(f"metadata field {key} is missing (not an econav policy)")
    try:
        schema = json.loads(props[key])
    except json.JSONDecodeError as e:
        raise PolicyError(f"metadata field {key} is not valid JSON ({e})") from None
    if type(schema) is int and schema == 1:
        raise PolicyError(
            f"metadata field {key} is 1: a schema-1 file's content hash covers the graph only, so its "
            f"metadata cannot be trusted, and this econav reads schema {SCHEMA_VERSION}; re-stamp it "
            "(econav export --restamp OLD.onnx --out NEW.onnx) or export it again from its checkpoint"
        )
    if type(schema) is not int or schema != SCHEMA_VERSION:
        raise PolicyError(f"metadata field {key} is {schema!r}; this econav reads {SCHEMA_VERSION}")


def parse_metadata(props: dict[str, str]) -> PolicyMetadata:
    """Decode and type-check the ``econav.*`` entries; PolicyError names the field at fault.

    Decoding checks no hash: :func:`check_integrity` does (:func:`read_metadata` runs both).
    """
    check_schema(props)
    known = {PREFIX + n for n in FIELDS + UNHASHED}
    unknown = sorted(k for k in props if k.startswith(PREFIX) and k not in known)
    if unknown:
        raise PolicyError(f"metadata field {unknown[0]} is not one of schema {SCHEMA_VERSION}")
    raw: dict[str, Any] = {}
    for name in (*FIELDS, CONTENT_HASH):
        key = PREFIX + name
        if key not in props:
            raise PolicyError(f"metadata field {key} is missing")
        try:
            raw[name] = json.loads(props[key])
        except json.JSONDecodeError as e:
            raise PolicyError(f"metadata field {key} is not valid JSON ({e})") from None
    signer = signature_fields(props)
    try:
        spec_fields = {f.name for f in fields(ObservationSpec)}
        if not isinstance(raw["obs_spec"], dict) or set(raw["obs_spec"]) != spec_fields:
            raise PolicyError(
                f"metadata field econav.obs_spec must have exactly the keys {sorted(spec_fields)}"
            )
        spec = ObservationSpec(**{k: float(v) for k, v in raw["obs_spec"].items()})
        w = raw["world"]
        world: PolicyWorld | None = None
        if w is not None:
            if not isinstance(w, dict) or set(w) != set(WORLD_KEYS):
                raise PolicyError(
                    f"metadata field econav.world must be null or have exactly the keys {list(WORLD_KEYS)}"
                )
            world = PolicyWorld(
                kind=str(w["kind"]),
                seed=int(w["seed"]),
                start=(float(w["start"][0]), float(w["start"][1])),
                start_yaw=float(w["start_yaw"]),
                goal=(float(w["goal"][0]), float(w["goal"][1])),
                goal_radius=float(w["goal_radius"]),
            )
        if not isinstance(raw["goal_conditioned"], bool):
            raise PolicyError("metadata field econav.goal_conditioned must be true or false")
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
            goal_conditioned=raw["goal_conditioned"],
            training=dict(raw["training"]),
            version=str(raw["version"]),
            content_hash=str(raw[CONTENT_HASH]),
            signer=None if signer is None else signer[1],
        )
    except PolicyError:
        raise
    except (TypeError, ValueError, KeyError, IndexError) as e:
        raise PolicyError(f"policy metadata is malformed ({type(e).__name__}: {e})") from None


def check_metadata(meta: PolicyMetadata) -> None:
    """Refuse metadata this econav cannot drive with; the message names the field."""
    layout = GOAL_OBS_NAMES if meta.goal_conditioned else OBS_NAMES
    if meta.obs_names != layout:
        kind = "a goal-conditioned" if meta.goal_conditioned else "a fixed-goal"
        raise PolicyError(
            f"metadata field econav.obs_names is {list(meta.obs_names)}; for {kind} policy this econav "
            f"builds the state {list(layout)}"
        )
    if (meta.world is None) != meta.goal_conditioned:
        raise PolicyError(
            "metadata field econav.world must be null for a goal-conditioned policy and a world for a "
            f"fixed-goal one; econav.goal_conditioned is {str(meta.goal_conditioned).lower()}"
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


def signature_fields(props: dict[str, str]) -> tuple[bytes, str] | None:
    """The decoded (signature, signer fingerprint) of a signed file, None for an unsigned one."""
    keys = (PREFIX + SIGNATURE, PREFIX + SIGNER)
    present = [k in props for k in keys]
    if not any(present):
        return None
    if not all(present):
        missing = keys[present.index(False)]
        raise PolicyError(
            f"metadata field {missing} is missing (a signature needs both {keys[0]} and {keys[1]})"
        )
    try:
        sig, signer = json.loads(props[keys[0]]), json.loads(props[keys[1]])
    except json.JSONDecodeError as e:
        raise PolicyError(f"metadata field {keys[0]} or {keys[1]} is not valid JSON ({e})") from None
    algo, _, text = sig.partition(":") if isinstance(sig, str) else ("", "", "")
    if algo != SIGNATURE_ALGORITHM:
        raise PolicyError(f'metadata field {keys[0]} is not "{SIGNATURE_ALGORITHM}:<base64>"')
    try:
        raw = base64.b64decode(text, validate=True)
    except binascii.Error:
        raise PolicyError(f"metadata field {keys[0]} is not valid base64") from None
    if not (isinstance(signer, str) and signer.startswith("sha256:")):
        raise PolicyError(f"metadata field {keys[1]} is not a sha256 key fingerprint")
    return raw, signer
