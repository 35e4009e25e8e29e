"""JSON Schemas of the wire messages, generated from the protocol dataclasses (for MCAP `jsonschema` records).

    python -c "from recorder.schema import json_schema; import json; print(json.dumps(json_schema('glh.Event'), indent=1))"

The MCAP channels carry the msgpack wire bytes as received (`message_encoding`
"msgpack"); each channel's schema record (`encoding` "jsonschema", name the
message's `schema` string, e.g. "glh.GloveSample") describes the map. Binary
fields (float32 arrays) are msgpack `bin`; their element type and shape are in
`x-glh-dtype` / `x-glh-shape` (a null dimension is inferred from the length).
"""  # noqa: E501 - one-line examples, pasted whole

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable
from functools import cache
from typing import Any

from protocol.messages import BY_SCHEMA, Message


def _num(lo: float, hi: float) -> dict[str, Any]:
    return {k: v for k, v in (("minimum", lo), ("maximum", hi)) if math.isfinite(v)}


#: field kind (protocol.messages descriptors) -> JSON Schema fragment
FIELD_SCHEMAS: dict[str, Callable[[dict[str, Any]], dict[str, Any]]] = {
    "int": lambda m: {"type": "integer", **_num(m["lo"], m["hi"])},
    "float": lambda m: {"type": "number", **_num(m["lo"], m["hi"])},
    "bool": lambda m: {"type": "boolean"},
    "text": lambda m: {"type": "string", "maxLength": m["max_len"],
                       **({"enum": list(m["choices"])} if m["choices"] else {})},
    "array": lambda m: {"type": "string", "contentMediaType": "application/octet-stream",
                        "description": "msgpack bin: little-endian float32, row-major",
                        "x-glh-dtype": "<f4", "x-glh-shape": list(m["shape"]), **_num(m["lo"], m["hi"])},
    "mask": lambda m: {"type": "integer", "minimum": 0, "maximum": (1 << m["n"]) - 1,
                       "description": f"bit mask of {m['n']} booleans, bit i = element i"},
    "strings": lambda m: {"type": "array", "items": {"type": "string"}},
    "ints": lambda m: {"type": "array", "items": {"type": "integer", **_num(m["lo"], m["hi"])}},
    "labels": lambda m: {"type": "object", "additionalProperties": {"type": "string"}},
}


@cache
def _schema(name: str) -> str:
    cls: type[Message] = BY_SCHEMA[name]
    props: dict[str, Any] = {"schema": {"const": cls.SCHEMA}, "v": {"const": cls.VERSION}}
    required = ["schema", "v"]
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        props[f.name] = FIELD_SCHEMAS[f.metadata["kind"]](dict(f.metadata))
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            required.append(f.name)
    doc = (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else cls.SCHEMA
    return json.dumps({"$schema": "https://json-schema.org/draft/2020-12/schema", "title": cls.SCHEMA,
                       "description": doc, "type": "object", "properties": props, "required": required,
                       "additionalProperties": False}, ensure_ascii=False)


def json_schema(name: str) -> dict[str, Any]:
    """The JSON Schema (as a dict) of the message type named `name` (e.g. "glh.GloveSample")."""
    return json.loads(_schema(name))


def json_schema_bytes(name: str) -> bytes:
    return _schema(name).encode()
