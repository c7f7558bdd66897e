"""JSON schemas made from dataclasses' type hints, so that a documented JSON form (a run's summary)
cannot drift from the code that writes it."""

from __future__ import annotations

import dataclasses
import inspect
import types
import typing
from typing import Any

DRAFT = "https://json-schema.org/draft/2020-12/schema"
SCALARS = {bool: "boolean", int: "integer", float: "number", str: "string", type(None): "null"}


def json_schema(cls: type) -> dict[str, Any]:
    """The schema of the JSON of `dataclasses.asdict(x)` for an `x` of dataclass `cls`: every field
    required, no other key allowed, nested dataclasses inline."""
    return {"$schema": DRAFT, **_schema(cls)}


def _schema(tp: Any) -> dict[str, Any]:
    if tp is Any:
        return {}
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        hints = typing.get_type_hints(tp)
        names = [f.name for f in dataclasses.fields(tp)]
        return {
            "title": tp.__name__,
            "description": " ".join((inspect.getdoc(tp) or "").split()),
            "type": "object",
            "properties": {name: _schema(hints[name]) for name in names},
            "required": names,
            "additionalProperties": False,
        }
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (types.UnionType, typing.Union):
        options = [_schema(a) for a in args]
        if all(option.keys() == {"type"} for option in options):  # `int | None`: {"type": ["integer", "null"]}
            return {"type": [option["type"] for option in options]}
        return {"anyOf": options}
    if origin is list or (origin is tuple and len(args) == 2 and args[1] is Ellipsis):
        return {"type": "array", "items": _schema(args[0])}
    if origin is dict and args[0] is str:
        return {"type": "object", "additionalProperties": _schema(args[1])}
    if tp in SCALARS:  # float: "number", which an integer is too
        return {"type": SCALARS[tp]}
    raise TypeError(f"no JSON schema for {tp!r}")
