"""Well-formed messages broken field by field: what a hostile peer sends, not what a bit flip makes.

Each mutant starts from a real message's wire map and changes one place in it (a field at any depth,
the envelope's `_v` and `_type` included): a value of the wrong type, an unhashable, deep nesting, a
huge or an empty value, a missing field or an extra one; past the systematic ones, random mixes of
two or three such changes. The property tests decode them all, and the `garbage` rogue publishes
them at a running fleet.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterator, Sequence
from typing import Any

import msgpack
import numpy as np

from protocol.messages import Message, encode

Path = tuple[str | int, ...]


def _nested(depth: int) -> list:
    value: list = []
    for _ in range(depth):
        value = [value]
    return value


#: (name, value) pairs that each replace one place in a message
BAD_VALUES: tuple[tuple[str, Any], ...] = (
    ("nil", None),
    ("true", True),
    ("false", False),
    ("zero", 0),
    ("negative", -1),
    ("huge int", 2**64 - 1),
    ("most negative", -(2**63)),
    ("float", 1.5),
    ("huge float", 1e308),
    ("NaN", math.nan),
    ("infinity", -math.inf),
    ("empty string", ""),
    ("string", "robot"),
    ("long string", "x" * 5000),
    ("empty bytes", b""),
    ("odd bytes", b"\x00\x01\x02"),
    ("NaN bytes", b"\x00\x00\xc0\x7f" * 8),
    ("empty list", []),
    ("list of lists", [[1], [2]]),
    ("list of maps", [{}, {"a": 1}]),
    ("long list", list(range(5000))),
    ("deep nesting", _nested(200)),
    ("empty map", {}),
    ("map", {"_v": 1, "_type": "scan"}),
    ("map in a list", [{"_type": []}]),
    ("unhashable list", [[]]),
)


def _paths(value: Any, path: Path = ()) -> Iterator[Path]:
    """Every place in a wire map: each key of each map and each item of each list, at any depth."""
    if isinstance(value, dict):
        for key, item in value.items():
            yield path + (key,)
            yield from _paths(item, path + (key,))
    elif isinstance(value, list):
        for i, item in enumerate(value[:3]):  # the first few items: the rest are alike
            yield path + (i,)
            yield from _paths(item, path + (i,))


def _parent(body: Any, path: Path) -> Any:
    for part in path[:-1]:
        body = body[part]
    return body


def _apply(body: dict, path: Path, op: str, value: Any = None) -> None:
    parent, last = _parent(body, path), path[-1]
    value = copy.deepcopy(value)  # a later change may reach inside it: never into BAD_VALUES
    if op == "replace":
        parent[last] = value
    elif op == "delete" and isinstance(parent, dict):
        del parent[last]
    elif op == "extra" and isinstance(parent, dict):
        parent[f"{last}_extra"] = value
    elif op == "delete":
        del parent[last]


def _copy(body: dict) -> dict:
    return msgpack.unpackb(msgpack.packb(body, use_bin_type=True), raw=False, strict_map_key=False)


def _pack(body: dict) -> bytes:
    return msgpack.packb(body, use_bin_type=True)


def systematic(samples: Sequence[Message]) -> Iterator[tuple[str, bytes]]:
    """Every place of every sample, with every bad value, deleted, and beside an extra field."""
    for msg in samples:
        body = msgpack.unpackb(encode(msg), raw=False)
        for path in _paths(body):
            where = f"{msg.TYPE}.{'.'.join(map(str, path))}"
            for name, value in BAD_VALUES:
                mutant = _copy(body)
                _apply(mutant, path, "replace", value)
                yield f"{where} = {name}", _pack(mutant)
            for op in ("delete", "extra"):
                mutant = _copy(body)
                _apply(mutant, path, op, 1)
                yield f"{where}: {op}", _pack(mutant)


def mixed(samples: Sequence[Message], rng: np.random.Generator) -> Iterator[tuple[str, bytes]]:
    """Without end: two or three changes at random places of a random sample."""
    bodies = [msgpack.unpackb(encode(m), raw=False) for m in samples]
    places = [list(_paths(b)) for b in bodies]
    while True:
        i = int(rng.integers(len(bodies)))
        mutant, what = _copy(bodies[i]), []
        for _ in range(int(rng.integers(2, 4))):
            live = [p for p in places[i] if _reachable(mutant, p)]
            if not live:
                break
            path = live[int(rng.integers(len(live)))]
            op = ("replace", "replace", "replace", "delete", "extra")[int(rng.integers(5))]
            name, value = BAD_VALUES[int(rng.integers(len(BAD_VALUES)))]
            _apply(mutant, path, op, value)
            what.append(f"{'.'.join(map(str, path))} {op} {name if op != 'delete' else ''}".strip())
        yield f"{samples[i].TYPE}: {'; '.join(what)}", _pack(mutant)


def _reachable(body: Any, path: Path) -> bool:
    """Whether `path` still leads somewhere in a mutant that earlier changes may have reshaped."""
    for part in path:
        if isinstance(body, dict) and part in body:
            body = body[part]
        elif isinstance(body, list) and isinstance(part, int) and part < len(body):
            body = body[part]
        else:
            return False
    return True


def mutants(samples: Sequence[Message], count: int, seed: int = 0) -> Iterator[tuple[str, bytes]]:
    """`count` mutants: the systematic ones first, then mixed ones (by `seed`)."""
    made = 0
    for item in systematic(samples):
        if made == count:
            return
        made += 1
        yield item
    for item in mixed(samples, np.random.default_rng(seed)):
        if made == count:
            return
        made += 1
        yield item
