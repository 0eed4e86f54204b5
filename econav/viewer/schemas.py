"""JSON Schemas of the telemetry channels, generated from the one declaration of each topic's
fields (:data:`econav.controller.telemetry.SCHEMA`), and the record form of a payload that
matches its schema.

Foxglove reads a JSON channel's schema to know its fields (the Plot panel's paths, the Raw
Message panel's tree) and refuses a schema it cannot map to message fields: every property needs
one ``type`` (not a list, not ``null``), array items a scalar or an object type, and an object
``properties``. A payload's record form is therefore its telemetry payload with

- a null value left out (a nullable field is not ``required``);
- an ``N x M`` matrix flattened row by row (``covariance``: 9 numbers);
- ``[x, y]`` point lists as ``{"x": .., "y": ..}`` objects (``route``, ``marked_obstacles``);
- ``{"cycle": k, "value": null}`` (a pose before the first estimate, no navigator) as ``{"cycle": k}``.

Both the MCAP recording and the live relay write that form, so one schema serves both.
"""

from __future__ import annotations

import re
from typing import Any, Final

from econav.controller.telemetry import CYCLE, SCHEMA, Field

SCHEMA_PREFIX: Final = "econav.telemetry."
"""Schema names: econav.telemetry.<topic>."""

TRUTH_FIELDS: Final[tuple[Field, ...]] = (
    CYCLE,
    Field("t", "number", "s", "sim time of the cycle"),
    Field("x", "number", "m", "true east position of the chassis centre"),
    Field("y", "number", "m", "true north position of the chassis centre"),
    Field("z", "number", "m", "true height of the chassis centre"),
    Field("yaw", "number", "rad", "true heading, counter-clockwise from east"),
    Field("wheels", "number[4]", "rad/s", "true wheel speeds (FL, FR, RL, RR)"),
    Field("bumper", "boolean", "-", "bumper contact"),
    Field("freewheel", "integer", "-", "cycles so far without an accepted command"),
    Field("battery_j", "number", "J", "the plant's metered battery energy since the sim started"),
)
"""The SIL's truth topic (econav/<robot>/sil/truth): one row of ``econav sim --truth``
(:data:`econav.commands.sim.TRUTH_COLUMNS`, the four wheel columns as one list)."""
TRUTH_SCHEMA_NAME: Final = "econav.sil.truth"

_FIXED = re.compile(r"number\[(\d+)\](?:\[(\d+)\])?")
_SCALARS: Final = {"number", "integer", "string", "boolean"}


def _describe(f: Field) -> str:
    unit = "" if f.unit == "-" else f" [{f.unit}]"
    return f"{f.doc}{unit}" + ("; absent when unknown" if f.nullable else "")


def field_schema(f: Field) -> dict[str, Any]:
    """The JSON Schema of one field's record form."""
    s: dict[str, Any]
    if f.type in _SCALARS:
        s = {"type": f.type}
        if f.values:
            s["enum"] = list(f.values)
    elif f.type == "number[]":
        s = {"type": "array", "items": {"type": "number"}}
    elif m := _FIXED.fullmatch(f.type):
        n = int(m[1]) * int(m[2] or 1)
        s = {"type": "array", "items": {"type": "number"}, "minItems": n, "maxItems": n}
        if m[2]:
            s["description"] = f"{m[1]} x {m[2]}, row by row"
    elif f.type == "xy[]":
        point = {
            "type": "object",
            "properties": {"x": {"type": "number"}, "y": {"type": "number"}},
            "required": ["x", "y"],
        }
        s = {"type": "array", "items": point}
    elif f.type == "counts":
        s = {"type": "object", "properties": {}, "additionalProperties": {"type": "integer"}}
    else:
        raise ValueError(f"field {f.name}: unknown type {f.type!r}")
    s["description"] = "; ".join(v for v in (_describe(f), s.get("description")) if v)
    return s


def object_schema(title: str, fields: tuple[Field, ...], optional: bool = False) -> dict[str, Any]:
    """The JSON Schema of a payload with these fields; ``optional``: only ``cycle`` is required
    (the payload may carry no fields at all)."""
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": {f.name: field_schema(f) for f in fields},
        "required": [f.name for f in fields if not f.nullable and (not optional or f.name == "cycle")],
    }


def topic_schema(topic: str) -> dict[str, Any]:
    """The JSON Schema of econav/<robot>/<topic>'s record form."""
    from econav.controller.telemetry import OPTIONAL_TOPICS

    return object_schema(SCHEMA_PREFIX + topic, SCHEMA[topic], topic in OPTIONAL_TOPICS)


def truth_schema() -> dict[str, Any]:
    return object_schema(TRUTH_SCHEMA_NAME, TRUTH_FIELDS)


def _value(f: Field, v: Any) -> Any:
    if f.type == "xy[]":
        return [{"x": p[0], "y": p[1]} for p in v]
    if _FIXED.fullmatch(f.type) and v and isinstance(v[0], list | tuple):
        return [x for row in v for x in row]
    return v


def record(topic: str, payload: dict[str, Any]) -> dict[str, Any]:
    """A telemetry payload (as :func:`econav.controller.telemetry.split` makes it) in the record
    form of its topic's schema; fields the declaration lacks are kept as they are."""
    fields = {f.name: f for f in SCHEMA.get(topic, ())}
    out: dict[str, Any] = {}
    for name, v in payload.items():
        if v is None:
            continue
        f = fields.get(name)
        out[name] = v if f is None else _value(f, v)
    return out
