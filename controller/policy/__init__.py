"""Policy files: the ONNX metadata schema and the onboard policy runtime (onnxruntime only), one
module a job: :mod:`.schema` (the fields and their checks), :mod:`.stamp` (the content hash),
:mod:`.signing` (Ed25519 signatures), :mod:`.runtime` (loading and running a policy).

A policy file is an ONNX model of the Q-network: input ``state`` float32 [batch, 8] (the Eq 11
state vector, :mod:`econav.controller.state`), or [batch, 17] for a goal-conditioned policy (Eq
11, then the goal and route in the body frame, :mod:`econav.controller.route`), output
``q_values`` float32 [batch, 6] (one per action of :mod:`econav.controller.actions`). Everything
the robot needs to use it correctly travels inside the file as ``metadata_props`` (string key
-> JSON value), declared once here in :data:`FIELDS` and used by the exporter (``export/``),
the validator (``econav validate``) and the controller.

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
| econav.world               | {kind, seed, start [m], start_yaw [rad], goal [m], goal_radius [m]}, |
|                            | or null for a goal-conditioned policy                           |
| econav.goal_conditioned    | false: the Eq 11 state holds no goal, the policy drives one route; |
|                            | true: the state holds the goal and route, it goes to any goal   |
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

from econav.controller.policy.runtime import (
    OnnxPolicy,
    check_signature,
    read_metadata,
    verify_signature,
)
from econav.controller.policy.schema import (
    ACTION_UNITS,
    CONTENT_HASH,
    DIGESTS,
    FIELDS,
    GRAPH_KEY,
    HEADER_KEY,
    INPUT_NAME,
    OPSET,
    OUTPUT_NAME,
    PREFIX,
    SCHEMA_VERSION,
    SIGNATURE,
    SIGNATURE_ALGORITHM,
    SIGNED_PREFIX,
    SIGNER,
    UNHASHED,
    WORLD_KEYS,
    PolicyMetadata,
    PolicyWorld,
    check_metadata,
    check_schema,
    current_metadata,
    parse_metadata,
)
from econav.controller.policy.signing import (
    check_signed,
    key_fingerprint,
    load_public_key,
    signed_message,
)
from econav.controller.policy.stamp import (
    ModelDigests,
    canonical_manifest,
    check_integrity,
    content_hash,
    graph_digest,
    manifest,
    read_model,
    sha256_digest,
    stamp,
)

__all__ = [
    "ACTION_UNITS",
    "CONTENT_HASH",
    "DIGESTS",
    "FIELDS",
    "GRAPH_KEY",
    "HEADER_KEY",
    "INPUT_NAME",
    "OPSET",
    "OUTPUT_NAME",
    "PREFIX",
    "SCHEMA_VERSION",
    "SIGNATURE",
    "SIGNATURE_ALGORITHM",
    "SIGNED_PREFIX",
    "SIGNER",
    "UNHASHED",
    "WORLD_KEYS",
    "ModelDigests",
    "OnnxPolicy",
    "PolicyMetadata",
    "PolicyWorld",
    "canonical_manifest",
    "check_integrity",
    "check_metadata",
    "check_schema",
    "check_signature",
    "check_signed",
    "content_hash",
    "current_metadata",
    "graph_digest",
    "key_fingerprint",
    "load_public_key",
    "manifest",
    "parse_metadata",
    "read_metadata",
    "read_model",
    "sha256_digest",
    "signed_message",
    "stamp",
    "verify_signature",
]
