"""What a fault scenario's checker reads from a run's log: who published what, and what the robots did.

Only the raw wire channels are read. Every valid message carries its sender, the sender's
incarnation (a restarted process is a new one) and a sequence number counted per incarnation, so a
message that was published but never logged shows up as a missing number: below the count in that
incarnation's final report, or (for one killed before it could report) a hole below the highest
number logged.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import msgpack

from logs.stream import read_stream
from protocol.identity import decode_from
from protocol.messages import (
    BatteryState,
    ClockTick,
    DecodeError,
    Odometry,
    ProcessReport,
    RobotStatus,
    TaskState,
    VelocityCommand,
)

MAX_LISTED = 20  # missing sequence numbers listed per sender (all are counted)


Publisher = tuple[str, int]  # (sender, incarnation)


def envelope(data: bytes) -> tuple[Publisher, int] | None:
    """((sender, incarnation), seq) of an invalid message, or None where they cannot be read."""
    try:
        body = msgpack.unpackb(data, raw=False)
    except Exception:  # anything at all may be in a rogue's payload
        return None
    if not isinstance(body, dict):
        return None
    sender, incarnation, seq = body.get("sender"), body.get("incarnation"), body.get("seq")
    if isinstance(sender, str) and type(incarnation) is int and type(seq) is int:
        return (sender, incarnation), seq
    return None


def read_log(path: Path, heard: dict[Publisher, int] | None = None) -> dict:
    """The log's messages boiled down for the checkers (JSON-ready). `heard`: what each process's
    final report said it published, as `dream run` heard it: where the log lacks the report, the
    messages past the last one it has are `unlogged` (a log cut short, or cut off for a while)."""
    seqs: dict[Publisher, set[int]] = defaultdict(set)
    top: dict[Publisher, int] = {}  # the highest number of each incarnation's valid messages
    published: dict[Publisher, int] = {}
    rejected: dict[Publisher, int] = {}
    statuses: list[dict] = []
    odom: dict[int, list[tuple[int, float, float]]] = defaultdict(list)
    commands: dict[int, list[tuple[int, float, float, int]]] = defaultdict(list)
    tasks: list[tuple[int, int, str, int]] = []  # (publish ns, robot, phase, goal): the publishers' wall clocks
    charge: dict[int, list[tuple[int, float]]] = defaultdict(list)  # robot -> (publish ns, state of charge)
    clock: dict[int, int] = {}  # tick -> when the world published it (wall ns)
    undecodable = 0

    def on_message(schema, channel, record) -> None:
        nonlocal undecodable
        if channel.message_encoding != "msgpack":
            return
        try:
            msg = decode_from(channel.topic, record.data)
        except DecodeError:
            # Logged but invalid (a rogue's garbage, an injected NaN scan): it still counts as logged
            # if its envelope names a sender and a sequence number.
            numbered = envelope(record.data)
            if numbered:
                seqs[numbered[0]].add(numbered[1])
            else:
                undecodable += 1
            return
        who = (msg.sender, msg.incarnation)
        seqs[who].add(msg.seq)
        top[who] = max(top.get(who, -1), msg.seq)
        if isinstance(msg, ProcessReport):
            published[who] = msg.published
            rejected[who] = msg.rejected
        elif isinstance(msg, RobotStatus):
            statuses.append(
                {"robot": msg.robot, "state": msg.state, "stamp": msg.stamp, "wall_ns": record.publish_time}
            )
        elif isinstance(msg, Odometry):
            odom[msg.robot].append((msg.tick, msg.v, msg.omega))
        elif isinstance(msg, VelocityCommand):
            commands[msg.robot].append((msg.tick, msg.v, msg.omega, record.publish_time))
        elif isinstance(msg, TaskState):
            tasks.append((record.publish_time, msg.robot, msg.phase, msg.goal))
        elif isinstance(msg, BatteryState):
            charge[msg.robot].append((record.publish_time, msg.soc))
        elif isinstance(msg, ClockTick):
            clock[msg.tick] = record.publish_time

    info = read_stream(path, on_message)
    return {
        "path": str(path),
        "complete": info.complete,
        "messages": info.wire_messages,
        "undecodable": undecodable,
        "lost": missing_numbers(seqs, published, top),
        "unlogged": unlogged(heard or {}, published, top),
        "published": by_sender(published),
        "rejected": by_sender(rejected),
        "logged_by": by_sender({who: len(seen) for who, seen in seqs.items()}),
        "statuses": statuses,
        "odom": {str(k): v for k, v in odom.items()},
        "commands": {str(k): v for k, v in commands.items()},
        "tasks": tasks,
        "charge": {str(k): v for k, v in charge.items()},
        "clock": {str(t): ns for t, ns in clock.items()},
    }


def by_sender(counts: dict[Publisher, int]) -> dict[str, int]:
    """Counts per incarnation summed per sender, as the checkers compare them with processes."""
    out: dict[str, int] = defaultdict(int)
    for (sender, _), n in sorted(counts.items()):
        out[sender] += n
    return dict(out)


def gaps(seen: set[int], expected: int) -> tuple[int, list[int]]:
    """How many of 0 .. expected-1 are not in `seen`, and the first few of them. Walks what was seen,
    never the range: a forged sequence number near 2**63 must not take the memory."""
    have = sorted(s for s in seen if s < expected)
    first: list[int] = []
    nxt = 0
    for s in have + [expected]:
        first.extend(range(nxt, min(s, nxt + MAX_LISTED - len(first))))
        nxt = s + 1
        if len(first) >= MAX_LISTED:
            break
    return expected - len(have), first


def unlogged(heard: dict[Publisher, int], logged: dict[Publisher, int], top: dict[Publisher, int]) -> dict[str, int]:
    """Per sender: messages its heard report counts past the last number the log has of it, for the
    incarnations whose report the log lacks (the holes below that number are `lost`)."""
    out: dict[str, int] = defaultdict(int)
    for who, n in sorted(heard.items()):
        if who not in logged and n > top.get(who, -1) + 1:
            out[who[0]] += n - top.get(who, -1) - 1
    return dict(out)


def missing_numbers(
    seqs: dict[Publisher, set[int]], published: dict[Publisher, int], top: dict[Publisher, int]
) -> dict[str, dict]:
    """Per sender: how many numbers are missing, over all its incarnations, and which, per incarnation
    in the order they started (the incarnation is the process's start time). Only incarnations that
    sent a valid message count: what garbage alone names is no process."""
    lost: dict[str, dict] = {}
    for who, highest in sorted(top.items()):
        count, first = gaps(seqs[who], published.get(who, highest + 1))
        if count:
            entry = lost.setdefault(who[0], {"count": 0, "first": [], "reported": True, "incarnations": {}})
            entry["count"] += count
            entry["first"] = (entry["first"] + first)[:MAX_LISTED]
            entry["reported"] = entry["reported"] and who in published
            entry["incarnations"][str(who[1])] = {"count": count, "first": first, "reported": who in published}
    return lost
