"""The JSON Schema of each message type, as stored in a recording's schema records.

One schema per message type: name = the message's ``SCHEMA``, encoding
``"jsonschema"``, data = :func:`json_schema` of the class, built from the fields'
:class:`~common.messages.Spec` so that it can never disagree with the decoder.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
from typing import Any

from common.messages import INT64_MAX, MAX_STR, Spec

PROFILE = "vrc"
MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"
JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"

_HEADER_DESCRIPTIONS = {
    "schema": "message schema name",
    "v": "schema version",
    "source": "id of the publishing agent",
    "seq": "per-publisher sequence number",
    "stamp_ns": "measurement time [UTC ns]",
    "sent_ns": "time the message was sent [UTC ns]",
}

# Layout of the packed (msgpack bin) fields, keyed by (class name, field name).
_PACKED = {
    ("RiskMap", "risk"): "packed uint8 (N,): risk * 255 per anchor of layout_id",
    ("RiskMap", "eta"): "packed uint8 (N,): smallest ETA per anchor in 0.1 s units, 255 = none (empty = not sent)",
    ("PlannedPath", "points"): "packed little-endian float32 (P,2): east/north [m] in the site frame",
    ("PlannedPath", "speed_limit_mps"): "packed little-endian float32 (P,): speed limit per point [m/s]",
    ("SiteMap", "anchors"): "packed little-endian float32 (N,2): anchor east/north [m] in the site frame",
    ("RouteInfo", "nodes"): "packed little-endian int32 (rows,cols): anchor ids, -1 = none",
    ("RouteInfo", "preset"): "packed uint8 (rows,cols): 1 where traffic rules allow the node",
    ("StaticInfo", "points"): "packed little-endian float32 (K,2): east/north [m] in the site frame",
}

# Unit suffixes of field names (longest first, so "_mps2" wins over "_s").
_UNITS = (
    ("_mps2", "[m/s^2]"),
    ("_mps", "[m/s]"),
    ("_deg", "[deg]"),
    ("_ns", "[UTC ns]"),
    ("_m", "[m]"),
    ("_s", "[s]"),
)


def json_schema(cls: type) -> dict:
    """A JSON Schema (draft 2020-12) document for a message dataclass.

    Built from each field's :class:`~common.messages.Spec` (``metadata["spec"]``):
    types, numeric ranges, enum choices, string/list/map size limits and nested
    list item schemas. Top-level messages get the header fields ``schema`` and
    ``v`` as constants. ``required`` lists what :func:`common.messages.decode`
    requires (fields without a default). Binary fields are msgpack ``bin``; in
    the JSON data model they are shown as base64 strings and their byte layout
    is in the field's description.
    """
    doc = _object_schema(cls)
    name = getattr(cls, "SCHEMA", "") or cls.__name__
    return {"$schema": JSON_SCHEMA_DIALECT, "title": name, **doc}


def _object_schema(cls: type) -> dict:
    """The object schema of one dataclass (a message or a list item)."""
    properties: dict[str, Any] = {}
    required: list[str] = []
    if getattr(cls, "SCHEMA", ""):
        properties["schema"] = {"const": cls.SCHEMA, "description": _HEADER_DESCRIPTIONS["schema"]}
        properties["v"] = {"const": cls.VERSION, "description": _HEADER_DESCRIPTIONS["v"]}
        required += ["schema", "v"]
    for fl in dataclasses.fields(cls):
        properties[fl.name] = _field_schema(cls, fl)
        if fl.default is dataclasses.MISSING and fl.default_factory is dataclasses.MISSING:
            required.append(fl.name)
    return {
        "description": inspect.cleandoc(cls.__doc__ or cls.__name__),
        "type": "object",
        "properties": properties,
        "required": required,
    }


def _field_schema(cls: type, fl: dataclasses.Field) -> dict:
    """Schema of one field: its spec's constraints, a description and its default."""
    spec: Spec = fl.metadata["spec"]
    out = _spec_schema(spec)
    description = _describe(cls.__name__, fl.name, spec)
    if description:
        out["description"] = description
    default = _default_of(fl)
    if default is not dataclasses.MISSING and not isinstance(default, bytes):
        out["default"] = default
    return out


def _spec_schema(spec: Spec) -> dict:
    """The type and constraint keywords of one spec (no description)."""
    k = spec.kind
    if k == "str":
        return _with_limit({"type": "string"}, "maxLength", spec.max_len)
    if k == "enum":
        return {"type": "string", "enum": list(spec.choices)}
    if k == "bool":
        return {"type": "boolean"}
    if k in ("int", "float"):
        out: dict[str, Any] = {"type": "integer" if k == "int" else "number"}
        if spec.lo is not None:
            out["minimum"] = spec.lo
        if spec.hi is not None:
            out["maximum"] = spec.hi
        return out
    if k == "bytes":
        return {"type": "string", "contentEncoding": "base64", "contentMediaType": "application/octet-stream"}
    if k == "list":
        return _with_limit({"type": "array", "items": _object_schema(spec.item)}, "maxItems", spec.max_len)
    if k == "list_str":
        items = {"type": "string", "maxLength": MAX_STR}
        return _with_limit({"type": "array", "items": items}, "maxItems", spec.max_len)
    if k in ("map_int", "map_float"):
        value = {"type": "integer", "minimum": -INT64_MAX, "maximum": INT64_MAX} if k == "map_int" \
            else {"type": "number"}
        out = {"type": "object", "propertyNames": {"maxLength": MAX_STR}, "additionalProperties": value}
        return _with_limit(out, "maxProperties", spec.max_len)
    raise AssertionError(f"unknown spec kind {k}")  # a programming error, not input


def _with_limit(schema: dict, keyword: str, limit: int | None) -> dict:
    if limit is not None:
        schema[keyword] = limit
    return schema


def _describe(cls_name: str, name: str, spec: Spec) -> str:
    """Human description: header meaning, packed layout or unit from the name suffix."""
    if spec.kind == "bytes":
        layout = _PACKED.get((cls_name, name), "packed bytes")
        limits = f"at most {spec.max_len} bytes" if spec.max_len is not None else "unbounded"
        if spec.multiple_of > 1:
            limits += f", length a multiple of {spec.multiple_of}"
        return f"{layout}; msgpack bin, {limits}"
    if name in _HEADER_DESCRIPTIONS:
        return _HEADER_DESCRIPTIONS[name]
    if spec.kind == "map_int":
        return "map of string to integer"
    if spec.kind == "map_float":
        return "map of string to number"
    for suffix, unit in _UNITS:
        if name.endswith(suffix):
            return unit
    return ""


def _default_of(fl: dataclasses.Field) -> Any:
    if fl.default is not dataclasses.MISSING:
        return fl.default
    if fl.default_factory is not dataclasses.MISSING:
        return fl.default_factory()
    return dataclasses.MISSING


def schema_text(cls: type) -> bytes:
    """The schema record's data for a message class: :func:`json_schema` as JSON."""
    return json.dumps(json_schema(cls), indent=1, sort_keys=False).encode()
