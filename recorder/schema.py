"""JSON Schemas of the wire messages, generated from the protocol dataclasses (for MCAP `jsonschema` records).

    python -c "from recorder.schema import json_schema as j; import json; print(json.dumps(j('glh.Event'), indent=1))"
    python -c "from recorder.schema import json_schema as j; print(j('glh.Target', arrays='numbers'))"

Two renderings of the same message map:

- `arrays="binary"` (what `glh record` stores beside its msgpack channels):
  the map as it travels. A float32 array is a msgpack `bin` of
  little-endian float32, row-major; rendered as JSON (as msgpack -> JSON
  transcoders do) it is a base64 string, so the schema says exactly that:
  `type: string`, `contentEncoding: base64`, `contentMediaType:
  application/octet-stream`, and for a fixed shape the exact base64 length.
  Element type, shape (a null dimension is inferred from the length), unit
  and value range are annotations (`x-glh-dtype`, `x-glh-shape`,
  `x-glh-unit`, `x-glh-minimum` / `x-glh-maximum`): range keywords never sit
  on a string. Bool masks are integer bit masks.
- `arrays="numbers"` (what `glh export foxglove` writes with JSON messages):
  every array is a JSON array of numbers (nested for 2-D), with
  `minItems`/`maxItems` for fixed dimensions, `minimum`/`maximum` on the
  items, and the unit in `description` and `x-glh-unit`; masks are arrays of
  booleans. `to_json(msg)` renders a decoded message this way.
"""

from __future__ import annotations

import dataclasses
import json
import math
from functools import cache
from typing import Any, Literal

import numpy as np

from protocol.messages import BY_SCHEMA, Message, message_fields

Arrays = Literal["binary", "numbers"]

#: field-name suffix -> unit (longest suffix first); names without one are dimensionless or raw
_UNIT_SUFFIXES: tuple[tuple[str, str], ...] = (
    ("_rad_s", "rad/s"), ("_rad", "rad"), ("_deg", "deg"), ("_ns", "ns"), ("_n", "N"), ("_m", "m"),
    ("_prob", "probability (0-1)"),
)
_UNIT_NAMES: dict[str, str] = {
    "raw_counts": "ADC counts", "setpoint": "actuator units (profile)", "position": "actuator units (profile)",
}


def unit_of(field_name: str) -> str | None:
    """The unit a field's name carries (`angle_rad` -> "rad", `force_n` -> "N"), or None."""
    if field_name in _UNIT_NAMES:
        return _UNIT_NAMES[field_name]
    for suffix, unit in _UNIT_SUFFIXES:
        if field_name.endswith(suffix):
            return unit
    return None


def _range(lo: float, hi: float, prefix: str = "") -> dict[str, Any]:
    return {f"{prefix}{k}": v for k, v in (("minimum", lo), ("maximum", hi)) if math.isfinite(v)}


def _unit(name: str) -> dict[str, Any]:
    u = unit_of(name)
    return {"x-glh-unit": u} if u else {}


def _shape_text(shape: tuple[int | None, ...]) -> str:
    return "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"


def _array_binary(name: str, m: dict[str, Any]) -> dict[str, Any]:
    shape: tuple[int | None, ...] = tuple(m["shape"])
    out: dict[str, Any] = {
        "type": "string", "contentEncoding": "base64", "contentMediaType": "application/octet-stream",
        "description": f"msgpack bin: little-endian float32, row-major, shape {_shape_text(shape)}"
                       + (f", unit {unit_of(name)}" if unit_of(name) else ""),
        "x-glh-dtype": "<f4", "x-glh-shape": list(shape), **_unit(name), **_range(m["lo"], m["hi"], "x-glh-"),
    }
    if all(s is not None for s in shape):  # fixed size: the base64 text has one exact length
        n_bytes = 4 * math.prod(s for s in shape if s is not None)
        out["minLength"] = out["maxLength"] = 4 * math.ceil(n_bytes / 3)
    return out


def _array_numbers(name: str, m: dict[str, Any]) -> dict[str, Any]:
    shape: tuple[int | None, ...] = tuple(m["shape"])
    # the bounds as float32, the values' own precision (float32(π) is a valid angle and a hair above π)
    node: dict[str, Any] = {"type": "number", **_range(float(np.float32(m["lo"])), float(np.float32(m["hi"])))}
    for dim in reversed(shape):
        node = {"type": "array", "items": node, **({"minItems": dim, "maxItems": dim} if dim is not None else {})}
    unit = unit_of(name)
    node["description"] = f"float32, shape {_shape_text(shape)}" + (f", unit {unit}" if unit else "")
    node.update(_unit(name))
    return node


def _field_schema(name: str, m: dict[str, Any], arrays: Arrays) -> dict[str, Any]:
    kind = m["kind"]
    if kind == "int":
        return {"type": "integer", **_range(m["lo"], m["hi"]), **_unit(name)}
    if kind == "float":
        return {"type": "number", **_range(m["lo"], m["hi"]), **_unit(name)}
    if kind == "bool":
        return {"type": "boolean"}
    if kind == "text":
        return {"type": "string", "maxLength": m["max_len"], **({"enum": list(m["choices"])} if m["choices"] else {})}
    if kind == "array":
        return _array_binary(name, m) if arrays == "binary" else _array_numbers(name, m)
    if kind == "mask":
        if arrays == "binary":
            return {"type": "integer", "minimum": 0, "maximum": (1 << m["n"]) - 1,
                    "description": f"bit mask of {m['n']} booleans, bit i = element i"}
        return {"type": "array", "items": {"type": "boolean"}, "minItems": m["n"], "maxItems": m["n"]}
    if kind == "strings":
        return {"type": "array", "items": {"type": "string"}}
    if kind == "ints":
        return {"type": "array", "items": {"type": "integer", **_range(m["lo"], m["hi"])}}
    if kind == "labels":
        return {"type": "object", "additionalProperties": {"type": "string"}}
    raise AssertionError(kind)  # pragma: no cover - a field kind this module does not know


@cache
def _schema(name: str, arrays: Arrays) -> str:
    cls: type[Message] = BY_SCHEMA[name]
    props: dict[str, Any] = {"schema": {"const": cls.SCHEMA}, "v": {"const": cls.VERSION}}
    required = ["schema", "v"]
    for f in message_fields(cls):
        props[f.name] = _field_schema(f.name, dict(f.metadata), arrays)
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            required.append(f.name)
    doc = (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else cls.SCHEMA
    return json.dumps({"$schema": "https://json-schema.org/draft/2020-12/schema", "title": cls.SCHEMA,
                       "description": doc, "type": "object", "properties": props, "required": required,
                       "additionalProperties": False}, ensure_ascii=False)


def json_schema(name: str, arrays: Arrays = "binary") -> dict[str, Any]:
    """The JSON Schema (as a dict) of the message type named `name` (e.g. "glh.GloveSample")."""
    return json.loads(_schema(name, arrays))


def json_schema_bytes(name: str, arrays: Arrays = "binary") -> bytes:
    return _schema(name, arrays).encode()


def to_json(msg: Message) -> dict[str, Any]:
    """A decoded message as the `arrays="numbers"` schema describes it (arrays as number lists)."""
    out: dict[str, Any] = {"schema": msg.SCHEMA, "v": msg.VERSION}
    for f in message_fields(type(msg)):
        v = getattr(msg, f.name)
        if isinstance(v, np.ndarray):
            # float32 values to 7 decimals: 0.025 rather than its float64 spelling 0.02500000037252903
            v = v.astype(bool).tolist() if f.metadata["kind"] == "mask" else np.round(v.astype(np.float64), 7).tolist()
        elif isinstance(v, tuple):
            v = list(v)
        elif isinstance(v, dict):
            v = dict(v)
        out[f.name] = v
    return out
