"""Re-stamping a policy file: the same graph and metadata with this schema's hash fields.

A schema-1 file's ``econav.content_hash`` is the digest of its graph alone, so its metadata is
unprotected and the controller refuses it. :func:`restamp` checks that old hash against the
graph, keeps every field's stored text (the schema field says 2 instead of 1), adds the
manifest and the content hash over the graph, the model header and all fields, optionally
signs it, and checks the result as the controller will. The graph's and the header's bytes are
copied unchanged, so the network's Q-values are the old file's bit for bit. A schema-2 file is
checked the same way and written with the same stamps: re-stamping one with a signing key signs
it (its own signature, if it has one and no key is given, is kept; it still verifies).

A re-stamp vouches only that the metadata is the one the file carried: a schema-1 file edited
after export is stamped as edited. Export again from the checkpoint where it is at hand.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Final

import onnx

from econav.controller.policy import (
    CONTENT_HASH,
    FIELDS,
    PREFIX,
    SCHEMA_VERSION,
    SIGNATURE,
    SIGNER,
    check_integrity,
    read_metadata,
    read_model,
)
from econav.errors import PolicyError
from econav.export.onnx_export import ExportResult, set_metadata_props, write_policy

if TYPE_CHECKING:
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

SCHEMA1_FIELDS: Final[tuple[str, ...]] = (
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
"""The ``econav.*`` fields of a schema-1 file; its content_hash is the graph's digest."""


def restamp_bytes(data: bytes, sign_key: str | Path | Ed25519PrivateKey | None = None) -> bytes:
    """A policy file's bytes re-stamped for this schema (see the module docstring).

    Raises:
        PolicyError: the file does not walk, is of another schema, or fails its old hash
            (the graph or a field changed after export); or the re-stamped file fails the
            controller's checks.
    """
    model, props = read_model(data)
    key = PREFIX + "schema"
    try:
        schema = json.loads(props[key]) if key in props else None
    except json.JSONDecodeError:
        schema = props[key]
    ours = {k: v for k, v in props.items() if k.startswith(PREFIX)}
    if schema == 1:
        unknown = sorted(set(ours) - {PREFIX + n for n in SCHEMA1_FIELDS})
        missing = [PREFIX + n for n in SCHEMA1_FIELDS if PREFIX + n not in ours]
        if unknown or missing:
            raise PolicyError(f"not a schema-1 policy file (unknown fields {unknown}, missing {missing})")
        if json.loads(ours[PREFIX + CONTENT_HASH]) != model.graph:
            raise PolicyError(
                f"metadata field {PREFIX}{CONTENT_HASH} does not match the graph (weights or graph changed "
                "after export); refusing to re-stamp it"
            )
        fields = {PREFIX + n: ours[PREFIX + n] for n in FIELDS}
        fields[key] = json.dumps(SCHEMA_VERSION)
    elif schema == SCHEMA_VERSION:
        check_integrity(model, props)
        fields = {PREFIX + n: ours[PREFIX + n] for n in FIELDS}
    else:
        raise PolicyError(
            f"metadata field {key} is {schema!r}; re-stamping reads schema 1 or {SCHEMA_VERSION}"
        )
    kept = None
    if sign_key is None and schema == SCHEMA_VERSION and PREFIX + SIGNATURE in ours:
        kept = {PREFIX + n: ours[PREFIX + n] for n in (SIGNATURE, SIGNER) if PREFIX + n in ours}
    out = set_metadata_props(onnx.load_from_string(data), fields, sign_key, kept)
    if read_model(out)[0] != model:
        raise RuntimeError(
            "re-stamping changed the graph's or header's bytes"
        )  # as set_metadata_props checks
    read_metadata(out)
    return out


def restamp(
    src: str | Path, out: str | Path, sign_key: str | Path | Ed25519PrivateKey | None = None
) -> ExportResult:
    """Re-stamp the policy file ``src`` to ``out`` (written atomically; ``out`` may be ``src``).

    Raises:
        PolicyError: as :func:`restamp_bytes`, or ``src`` cannot be read ("file").
    """
    try:
        data = Path(src).read_bytes()
    except OSError as e:
        raise PolicyError(f"{src}: cannot read policy file ({e.strerror or e})", "file") from None
    try:
        stamped = restamp_bytes(data, sign_key)
    except PolicyError as e:
        raise PolicyError(f"{src}: {e}", e.check) from None
    return write_policy(stamped, out)
