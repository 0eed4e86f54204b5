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
| econav.digests             | the manifest: {"graph": digest, "header": digest, key: digest of its value} |
| econav.content_hash        | "sha256:<hex>" of the canonical manifest                        |
| econav.signature           | optional: "ed25519:<base64>" over the content hash              |
| econav.signer              | optional: fingerprint "sha256:<hex>" of the signer's public key |

The content hash covers the graph, the model header and every other ``econav.*`` field (the
fields of the table above but the last four). Each is digested on its own, "sha256:<hex>": the
graph over the bytes of the ModelProto ``graph`` field exactly as stored (weights included),
the header over the ModelProto's other fields but metadata_props as stored (ir_version and
opset_import, which say how onnxruntime reads the graph; producer, doc_string), a field over the
UTF-8 bytes of its value exactly as stored. Those digests form the manifest, key -> digest (the
graph under "graph", the header under "header"); :func:`canonical_manifest` writes it as JSON
with sorted keys and no spaces, and the content hash is the SHA-256 of that text. The manifest
is stored as ``econav.digests`` so that a loader which recomputes it can name the field that
changed, was added or was removed: the stored manifest must equal the recomputed one, and the
content hash must be the hash of it. The bytes are walked by hand (:func:`read_model`), without
the ``onnx`` package, and a key that appears twice is refused.

The hash catches any edit, and names the field of an edit that leaves the stamps alone; whoever
recomputes the stamps too makes a consistent file, which only a signature tells apart. The
optional Ed25519 signature signs :func:`signed_message` of the content hash, so it covers all
the hash covers; the signature and signer fields are outside the hash. With a trusted key
(``OnnxPolicy(trusted_key=...)``) an unsigned, otherwise signed or wrongly signed file is
refused. A schema-1 file (its hash covers the graph only) is refused: re-stamp it with
``econav export --restamp``.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

import numpy as np
from numpy.typing import NDArray

from econav.controller.actions import ACTION_TABLE, N_ACTIONS, WHEEL_ORDER
from econav.controller.state import OBS_NAMES, OBS_SIZE, ObservationSpec
from econav.errors import PolicyError
from econav.protocol.timing import CONTROL_HZ, DECISION_DT

if TYPE_CHECKING:
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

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
    world: PolicyWorld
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
            "world": {k: getattr(self.world, k) for k in WORLD_KEYS},
            "goal_conditioned": self.goal_conditioned,
            "training": self.training,
            "version": self.version,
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
    signer = _signature_fields(props)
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
            content_hash=str(raw[CONTENT_HASH]),
            signer=None if signer is None else signer[1],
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


# ---- protobuf wire format: just enough to find ModelProto.graph and its metadata_props -------
_GRAPH_FIELD: Final[int] = 7
_METADATA_FIELD: Final[int] = 14
"""ModelProto.metadata_props: repeated StringStringEntryProto {key = 1, value = 2}."""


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


def _fields(buf: bytes) -> Iterator[tuple[int, bytes | None, bytes]]:
    """(field number, payload, the field's bytes) of each field of one protobuf message; the
    payload of a length-delimited field is its bytes, of any other None."""
    i = 0
    while i < len(buf):
        start = i
        key, i = _varint(buf, i)
        number, wire = key >> 3, key & 7
        payload = None
        if wire == 0:
            _, i = _varint(buf, i)
        elif wire == 1:
            i += 8
        elif wire == 5:
            i += 4
        elif wire == 2:
            length, i = _varint(buf, i)
            if i + length > len(buf):
                raise PolicyError(
                    "not an ONNX model (truncated: a field runs past the end of the file)", "file"
                )
            payload = buf[i : i + length]
            i += length
        else:
            raise PolicyError(f"not an ONNX model (protobuf wire type {wire} at byte {i})", "file")
        if i > len(buf):
            raise PolicyError("not an ONNX model (truncated protobuf)", "file")
        yield number, payload, buf[start:i]


def _digest(data: bytes) -> str:
    return "sha256:" + hashlib.sha256(data).hexdigest()


def _text(data: bytes) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise PolicyError("not an ONNX model (a metadata string is not UTF-8)", "file") from None


@dataclass(frozen=True)
class ModelDigests:
    """Digests of the parts of an ONNX ModelProto outside its metadata_props, each over its
    bytes exactly as stored."""

    graph: str
    """The ``graph`` field's payload: nodes, weights, inputs and outputs."""
    header: str
    """Every other field (ir_version, opset_import, producer, doc_string, ...) in file order."""


def read_model(model_bytes: bytes) -> tuple[ModelDigests, dict[str, str]]:
    """The digests and the metadata_props (exactly as stored) of an ONNX ModelProto.

    Raises:
        PolicyError: the bytes are not a well-formed protobuf message with exactly one graph
            ("file"), or an ``econav.*`` key appears twice ("metadata").
    """
    graph: bytes | None = None
    header = hashlib.sha256()
    props: dict[str, str] = {}
    for number, payload, raw in _fields(model_bytes):
        if number == _GRAPH_FIELD and payload is not None:
            if graph is not None:
                raise PolicyError("not an ONNX model (two graphs)", "file")
            graph = payload
        elif number == _METADATA_FIELD and payload is not None:
            entry = {n: v for n, v, _ in _fields(payload) if v is not None and n in (1, 2)}
            key, value = _text(entry.get(1, b"")), _text(entry.get(2, b""))
            if key in props and key.startswith(PREFIX):
                raise PolicyError(f"metadata field {key} appears twice")
            props.setdefault(key, value)
        else:
            header.update(raw)
    if graph is None:
        raise PolicyError("not an ONNX model (no graph)", "file")
    return ModelDigests(_digest(graph), "sha256:" + header.hexdigest()), props


def graph_digest(model_bytes: bytes) -> str:
    """ "sha256:<hex>" of the serialized graph field of an ONNX ModelProto.

    Raises:
        PolicyError: the bytes are not a well-formed protobuf message with exactly one graph.
    """
    return read_model(model_bytes)[0].graph


# ---- the content hash ---------------------------------------------------------------------
def manifest(model: ModelDigests, props: dict[str, str]) -> dict[str, str]:
    """The digests the content hash covers: the graph's, the model header's, and each hashed
    ``econav.*`` field's (every one but :data:`UNHASHED`) over the UTF-8 bytes of its value."""
    out = {GRAPH_KEY: model.graph, HEADER_KEY: model.header}
    for key, value in props.items():
        if key.startswith(PREFIX) and key[len(PREFIX) :] not in UNHASHED:
            out[key] = _digest(value.encode("utf-8"))
    return out


def canonical_manifest(digests: dict[str, str]) -> str:
    """The manifest as the text that is stored and hashed: JSON, sorted keys, no spaces."""
    return json.dumps(digests, sort_keys=True, separators=(",", ":"))


def content_hash(digests: dict[str, str]) -> str:
    """ "sha256:<hex>" of the canonical manifest."""
    return _digest(canonical_manifest(digests).encode("utf-8"))


def stamp(props: dict[str, str], model: ModelDigests) -> dict[str, str]:
    """``props`` (the hashed fields) with ``econav.digests`` and ``econav.content_hash`` added."""
    stamped = [k for k in props if k.startswith(PREFIX) and k[len(PREFIX) :] in UNHASHED]
    if stamped:
        raise ValueError(f"stamp() takes the hashed fields only, not {stamped}")
    digests = manifest(model, props)
    return {
        **props,
        PREFIX + DIGESTS: canonical_manifest(digests),
        PREFIX + CONTENT_HASH: json.dumps(content_hash(digests)),
    }


def check_integrity(model: ModelDigests, props: dict[str, str]) -> str:
    """The content hash of a stamped file after checking it; a mismatch names each field that
    changed, was added or was removed after export.

    Raises:
        PolicyError: the graph or a field differs from the stored manifest, or the stored
            manifest does not hash to the stored content hash ("metadata").
    """
    for name in (DIGESTS, CONTENT_HASH):
        if PREFIX + name not in props:
            raise PolicyError(f"metadata field {PREFIX}{name} is missing")
    try:
        stored = json.loads(props[PREFIX + DIGESTS])
        stored_hash = json.loads(props[PREFIX + CONTENT_HASH])
    except json.JSONDecodeError as e:
        raise PolicyError(
            f"metadata field {PREFIX}{DIGESTS} or {PREFIX}{CONTENT_HASH} is not valid JSON ({e})"
        ) from None
    if not (isinstance(stored, dict) and all(isinstance(v, str) for v in stored.values())):
        raise PolicyError(f"metadata field {PREFIX}{DIGESTS} is not a map of key to digest")
    if not (isinstance(stored_hash, str) and stored_hash.startswith("sha256:")):
        raise PolicyError(f"metadata field {PREFIX}{CONTENT_HASH} is not a sha256 digest")
    actual = manifest(model, props)
    problems = []
    if stored.get(GRAPH_KEY) != model.graph:
        problems.append("the graph (weights or nodes) changed after export (hash mismatch)")
    if stored.get(HEADER_KEY) != model.header:
        problems.append(
            "the model header (ir_version, opset_import, producer or doc_string) changed after export "
            "(hash mismatch)"
        )
    for key in sorted((set(stored) | set(actual)) - {GRAPH_KEY, HEADER_KEY}):
        if key not in actual:
            problems.append(f"metadata field {key} is missing (removed after export: hash mismatch)")
        elif key not in stored:
            problems.append(f"metadata field {key} was added after export (not covered by the content hash)")
        elif stored[key] != actual[key]:
            problems.append(f"metadata field {key} changed after export (hash mismatch)")
    if problems:
        raise PolicyError("; ".join(problems))
    if props[PREFIX + DIGESTS] != canonical_manifest(actual):
        raise PolicyError(f"metadata field {PREFIX}{DIGESTS} changed after export (not in canonical form)")
    if content_hash(actual) != stored_hash:
        raise PolicyError(
            f"metadata field {PREFIX}{CONTENT_HASH} or {PREFIX}{DIGESTS} changed after export "
            "(the manifest does not hash to the content hash)"
        )
    return stored_hash


# ---- signatures ---------------------------------------------------------------------------
def signed_message(content_hash: str) -> bytes:
    """The bytes an Ed25519 policy signature signs: :data:`SIGNED_PREFIX` + the content hash."""
    return SIGNED_PREFIX + content_hash.encode("ascii")


def key_fingerprint(public_key: Ed25519PublicKey) -> str:
    """ "sha256:<hex>" of the 32 raw bytes of an Ed25519 public key."""
    from cryptography.hazmat.primitives.serialization import Encoding, PublicFormat

    return _digest(public_key.public_bytes(Encoding.Raw, PublicFormat.Raw))


def load_public_key(key: str | Path | bytes | Ed25519PublicKey) -> Ed25519PublicKey:
    """An Ed25519 public key from a PEM file's path, PEM bytes, or the key itself.

    The PEM is a SubjectPublicKeyInfo ("-----BEGIN PUBLIC KEY-----"), as written by
    ``econav keygen`` or ``openssl pkey -in KEY.pem -pubout``.

    Raises:
        PolicyError: unreadable, not PEM, or not an Ed25519 public key ("signature").
    """
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey
    from cryptography.hazmat.primitives.serialization import load_pem_public_key

    if isinstance(key, Ed25519PublicKey):
        return key
    where = "the trusted key" if isinstance(key, bytes) else f"trusted key {key}"
    if isinstance(key, bytes):
        pem = key
    else:
        try:
            pem = Path(key).read_bytes()
        except OSError as e:
            raise PolicyError(f"{where}: cannot read it ({e.strerror or e})", "signature") from None
    try:
        loaded = load_pem_public_key(pem)
    except (ValueError, TypeError) as e:
        raise PolicyError(f"{where}: not a PEM public key ({e})", "signature") from None
    if not isinstance(loaded, Ed25519PublicKey):
        raise PolicyError(f"{where}: a {type(loaded).__name__}, not an Ed25519 public key", "signature")
    return loaded


def _signature_fields(props: dict[str, str]) -> tuple[bytes, str] | None:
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


def check_signed(props: dict[str, str], content_hash: str, trusted_key: Ed25519PublicKey) -> str:
    """The signer's fingerprint when the file is signed by ``trusted_key`` over ``content_hash``
    (checked beforehand by :func:`check_integrity`).

    Raises:
        PolicyError: unsigned, signed by another key, or a signature that does not verify
            ("signature").
    """
    from cryptography.exceptions import InvalidSignature

    trusted = key_fingerprint(trusted_key)
    try:
        fields_ = _signature_fields(props)
    except PolicyError as e:
        raise PolicyError(str(e), "signature") from None
    if fields_ is None:
        raise PolicyError(
            f"the policy is not signed (no {PREFIX}{SIGNATURE}); a trusted key ({trusted}) needs a file "
            "signed with econav export --sign-key",
            "signature",
        )
    sig, signer = fields_
    if signer != trusted:
        raise PolicyError(
            f"the policy is signed by key {signer}, not by the trusted key {trusted}", "signature"
        )
    try:
        trusted_key.verify(sig, signed_message(content_hash))
    except InvalidSignature:
        raise PolicyError(
            f"metadata field {PREFIX}{SIGNATURE} does not verify with the trusted key {trusted}: the "
            f"content hash {content_hash} is not the one signed (graph or metadata changed after signing)",
            "signature",
        ) from None
    return signer


def read_metadata(
    model_bytes: bytes, trusted_key: str | Path | bytes | Ed25519PublicKey | None = None
) -> PolicyMetadata:
    """The checked metadata of a policy file's bytes, without onnxruntime: the file walks
    (:func:`read_model`), its schema is this econav's, the content hash covers the graph and
    every field (:func:`check_integrity`), with ``trusted_key`` it is signed by that key
    (:func:`check_signed`), and the fields decode and fit this econav (:func:`check_metadata`).

    Raises:
        PolicyError: naming the check ("file", "metadata", "signature") and the field.
    """
    model, props = read_model(model_bytes)
    check_schema(props)
    digest = check_integrity(model, props)
    if trusted_key is not None:
        check_signed(props, digest, load_public_key(trusted_key))
    meta = parse_metadata(props)
    check_metadata(meta)
    return meta


def verify_signature(
    policy_path: str | Path, trusted_public_key: str | Path | bytes | Ed25519PublicKey
) -> str:
    """The signer's fingerprint when the policy file is intact and signed by the trusted key.

    Raises:
        PolicyError: the file is unreadable, fails its content hash (the field named), or is
            unsigned, signed by another key, or wrongly signed ("signature").
    """
    key = load_public_key(trusted_public_key)
    try:
        data = Path(policy_path).read_bytes()
    except OSError as e:
        raise PolicyError(f"{policy_path}: cannot read policy file ({e.strerror or e})", "file") from None
    try:
        model, props = read_model(data)
        check_schema(props)
        return check_signed(props, check_integrity(model, props), key)
    except PolicyError as e:
        raise PolicyError(f"{policy_path}: {e}", e.check) from None


# ---- the onboard runtime ---------------------------------------------------------------------
class OnnxPolicy:
    """A validated policy file run by onnxruntime on the CPU, one state at a time.

    Loading checks, in order: the file can be read and walked; its metadata passes
    :func:`read_metadata` (schema, content hash over the graph and every field, with
    ``trusted_key`` the Ed25519 signature of that key, and the fields against this econav);
    onnxruntime opens it; the model has one float32 input ``state`` [N, 8] and one float32
    output ``q_values`` [N, 6]; and a probe state gives finite Q-values. Any failure raises
    PolicyError naming it.

    Args:
        path: the policy file.
        threads: onnxruntime's intra-op threads.
        trusted_key: an Ed25519 public key (PEM file path, PEM bytes or the key) the file must
            be signed by; None accepts a file signed or not.
    """

    def __init__(
        self,
        path: str | Path,
        threads: int = 1,
        trusted_key: str | Path | bytes | Ed25519PublicKey | None = None,
    ) -> None:
        import onnxruntime as ort

        self.path = Path(path)
        try:
            data = self.path.read_bytes()
        except OSError as e:
            raise PolicyError(f"{path}: cannot read policy file ({e.strerror or e})", "file") from None
        if not data:
            raise PolicyError(f"{path}: empty policy file", "file")
        try:
            self.metadata = read_metadata(data, trusted_key)
        except PolicyError as e:
            raise PolicyError(f"{path}: {e}", e.check) from None
        self.verified_signer = self.metadata.signer if trusted_key is not None else None
        """The signer's fingerprint when a trusted key verified the file, else None."""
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
