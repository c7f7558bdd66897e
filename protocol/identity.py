"""Identity comes from the key, never from the payload.

A key names who may speak on it: robot k's commands, battery, task, status and map come from
`agent/k`, its scans and odometry from `world`, `alloc/k` from `agent/k`, `report/<role>/k` from
that process. A secure run's router lets only robot k's credentials put on robot k's keys
(`protocol.access`); this module makes the payload agree with the key, so that robot 1, with its
own credentials and keys, cannot write "robot 2" or "agent/2" inside a message and be believed.
A message that names another identity is rejected like a malformed one (`DecodeError`).
"""

from __future__ import annotations

from typing import overload

from protocol.keys import parse_index
from protocol.messages import DecodeError, M, Message, ProcessReport, decode

#: robot topics that the world publishes; every other robot topic is its agent's
WORLD_TOPICS = frozenset({"scan", "odom"})
#: key kinds that name their speaker, and how many parts follow the kind: robot/<k>/<topic>,
#: alloc/<k>, report/<role>/<k>
BOUND = {"robot": 2, "alloc": 1, "report": 2}


def speaker(key: str) -> tuple[str, int | None] | None:
    """(sender, robot) that `key` binds a message to, robot None where the key names no robot; None
    for keys with no rule (outside `dream/<run>/`, or `ctl/...`). A robot, allocation or report key
    of another shape (`robot/x/cmd_vel`) names nobody who may speak: `DecodeError`."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != "dream":
        return None
    kind, rest = parts[2], parts[3:]
    if kind == "world":
        return "world", None
    if kind not in BOUND:
        return None
    k = parse_index(rest[-1] if kind in ("alloc", "report") else rest[0]) if rest else None
    if k is None or len(rest) != BOUND[kind]:
        raise DecodeError(f"no process may speak on {key[:160]!r}")
    if kind == "robot":
        return ("world" if rest[1] in WORLD_TOPICS else f"agent/{k}"), k
    if kind == "alloc":
        return f"agent/{k}", k
    return (f"agent/{k}" if rest[0] == "agent" else rest[0]), None


def check(key: str, msg: Message) -> None:
    """Raise `DecodeError` unless `msg`'s sender, robot and (for a report) role agree with `key`."""
    bound = speaker(key)
    if bound is None:
        return
    sender, robot = bound
    if msg.sender != sender:
        raise DecodeError(f"sender {msg.sender[:64]!r} may not speak on {key} (only {sender!r})")
    said = getattr(msg, "robot", robot)
    if robot is not None and said != robot:
        raise DecodeError(f"a message about robot {said} on robot {robot}'s key {key}")
    parts = key.split("/")
    if isinstance(msg, ProcessReport) and parts[2] == "report" and (msg.role, str(msg.index)) != tuple(parts[3:]):
        raise DecodeError(f"a report of {msg.role[:32]}/{msg.index} on {key}")


@overload
def decode_from(key: str, data: bytes, expected: None = None) -> Message: ...
@overload
def decode_from(key: str, data: bytes, expected: type[M]) -> M: ...
def decode_from(key: str, data: bytes, expected: type[Message] | None = None) -> Message:
    """`decode`, then `check` against the key it came on."""
    msg = decode(data, expected)
    check(key, msg)
    return msg
