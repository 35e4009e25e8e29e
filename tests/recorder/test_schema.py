"""The jsonschema records describe the messages honestly: checked with the third-party `jsonschema` validator.

    .venv/bin/pytest -q tests/recorder/test_schema.py
"""

from __future__ import annotations

import base64

import msgpack
import numpy as np
import pytest
from jsonschema import Draft202012Validator

from protocol import codec
from protocol.messages import BY_SCHEMA, Command, Event, GloveSample, HandState, RawMocapFrame, RawTactileFrame, Target
from protocol.topology import NUM_HAND_JOINTS, NUM_NODES
from recorder.schema import json_schema, to_json, unit_of

RANGE_KEYS = {"minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum"}


def examples() -> list:
    z = np.zeros(NUM_NODES, np.float32)
    f32 = np.float32
    return [
        GloveSample.example(),
        RawTactileFrame("r", 1, 2, 7, 3, z + 100.0, z + 1.5),
        RawMocapFrame("r", 1, 2, "left", 9, "a", np.zeros((NUM_HAND_JOINTS, 3), f32), np.zeros(NUM_HAND_JOINTS, f32)),
        Target("r", 1, 2, 3, "tk-stgn", np.full((3, NUM_NODES), 0.4, f32), np.full((3, NUM_NODES), 2.0, f32), 0.7),
        Command("r", 1, 2, 3, "inspire-left", ("a", "b"), np.array([1.0, 2.0], f32), np.array([3.0, 4.0], f32)),
        HandState("r", 1, 2, 3, "inspire-left", ("a",), np.array([5.0], f32), np.array([-1.0], f32), (0,), (0,)),
        Event("r", 1, 2, "start", 0, {"object": "jar"}),
    ]


def _walk(node, path="$"):
    if isinstance(node, dict):
        yield path, node
        for k, v in node.items():
            yield from _walk(v, f"{path}.{k}")
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _walk(v, f"{path}[{i}]")


def _as_json(obj):
    """msgpack -> JSON the way generic transcoders do it: bin becomes base64 text."""
    if isinstance(obj, bytes):
        return base64.b64encode(obj).decode()
    if isinstance(obj, dict):
        return {k: _as_json(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_as_json(v) for v in obj]
    return obj


@pytest.mark.parametrize("arrays", ["binary", "numbers"])
def test_every_schema_is_valid_and_puts_no_range_on_a_string(arrays: str) -> None:
    for name in BY_SCHEMA:
        schema = json_schema(name, arrays)
        Draft202012Validator.check_schema(schema)
        for path, node in _walk(schema):
            if node.get("type") == "string":
                assert not RANGE_KEYS & node.keys(), f"{name} {path}: range keyword on a string"


@pytest.mark.parametrize("msg", examples(), ids=lambda m: m.SCHEMA)
def test_wire_bytes_rendered_as_json_match_the_binary_schema(msg) -> None:
    doc = _as_json(msgpack.unpackb(codec.encode(msg), raw=False))
    Draft202012Validator(json_schema(msg.SCHEMA, "binary")).validate(doc)


@pytest.mark.parametrize("msg", examples(), ids=lambda m: m.SCHEMA)
def test_to_json_matches_the_numbers_schema(msg) -> None:
    schema = json_schema(msg.SCHEMA, "numbers")
    Draft202012Validator(schema).validate(to_json(msg))


def test_numbers_schema_rejects_what_the_codec_rejects() -> None:
    v = Draft202012Validator(json_schema("glh.GloveSample", "numbers"))
    doc = to_json(GloveSample.example())
    assert v.is_valid(doc)
    too_strong = {**doc, "force_n": [31.0] * NUM_NODES}  # forces above 30 N are a fault
    short = {**doc, "angle_rad": [0.0] * (NUM_NODES - 1)}
    assert not v.is_valid(too_strong) and not v.is_valid(short)
    binary = json_schema("glh.GloveSample", "binary")["properties"]["force_n"]
    assert binary["contentEncoding"] == "base64" and binary["x-glh-maximum"] == 30.0
    assert binary["minLength"] == binary["maxLength"] == len(base64.b64encode(bytes(4 * NUM_NODES)))


def test_units_in_the_numbers_schema() -> None:
    props = json_schema("glh.GloveSample", "numbers")["properties"]
    assert props["angle_rad"]["x-glh-unit"] == "rad"
    assert props["angular_velocity_rad_s"]["x-glh-unit"] == "rad/s"
    assert props["force_n"]["x-glh-unit"] == "N" and "unit N" in props["force_n"]["description"]
    assert props["t_capture_ns"]["x-glh-unit"] == "ns"
    assert unit_of("skeleton_id") is None


def test_edge_values_stay_valid_in_json() -> None:
    """float32 bounds (π as float32 is a hair above π) and the 7-decimal JSON rendering stay inside the schema."""
    s = GloveSample.example()
    s.angle_rad = np.full(NUM_NODES, np.pi, np.float32)
    s.angle_rad[0] = -np.float32(np.pi)
    s.force_n = np.full(NUM_NODES, 30.0, np.float32)
    doc = to_json(s)
    Draft202012Validator(json_schema("glh.GloveSample", "numbers")).validate(doc)
    assert doc["bone_length_m"][0] == 0.03  # not 0.029999999329447746
