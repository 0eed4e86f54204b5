"""A policy file's content hash: its ONNX bytes walked by hand (no ``onnx`` package), the
manifest of digests, the stamp the exporter writes and the check a loader makes, naming the
field that changed (see :mod:`econav.controller.policy`)."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Final

from econav.controller.policy.schema import (
    CONTENT_HASH,
    DIGESTS,
    GRAPH_KEY,
    HEADER_KEY,
    PREFIX,
    UNHASHED,
)
from econav.errors import PolicyError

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


def sha256_digest(data: bytes) -> str:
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
    return ModelDigests(sha256_digest(graph), "sha256:" + header.hexdigest()), props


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
            out[key] = sha256_digest(value.encode("utf-8"))
    return out


def canonical_manifest(digests: dict[str, str]) -> str:
    """The manifest as the text that is stored and hashed: JSON, sorted keys, no spaces."""
    return json.dumps(digests, sort_keys=True, separators=(",", ":"))


def content_hash(digests: dict[str, str]) -> str:
    """ "sha256:<hex>" of the canonical manifest."""
    return sha256_digest(canonical_manifest(digests).encode("utf-8"))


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
