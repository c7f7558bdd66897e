"""What a fault scenario's checker reads from a run's log: who published what, and what the robots did.

Only the raw wire channels are read. Every valid message carries its sender and a per-sender
sequence number, so a message that was published but never logged shows up as a missing number:
below the count in its sender's final report, or (for a sender killed before it could report) a
hole below the highest number logged.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import msgpack

from logs.stream import read_stream
from protocol.messages import (DecodeError, Odometry, ProcessReport, RobotStatus, VelocityCommand, decode)

MAX_LISTED = 20   # missing sequence numbers listed per sender (all are counted)


def envelope(data: bytes) -> tuple[str, int]:
    """(sender, seq) of an invalid message, or ("", 0) where they cannot be read."""
    try:
        body = msgpack.unpackb(data, raw=False)
    except Exception:   # anything at all may be in a rogue's payload
        return "", 0
    if isinstance(body, dict) and isinstance(body.get("sender"), str) and isinstance(body.get("seq"), int):
        return body["sender"], body["seq"]
    return "", 0


def read_log(path: Path) -> dict:
    """The log's messages boiled down for the checkers (JSON-ready)."""
    seqs: dict[str, set[int]] = defaultdict(set)
    published: dict[str, int] = {}
    rejected: dict[str, int] = {}
    statuses: list[dict] = []
    odom: dict[int, list[tuple[int, float, float]]] = defaultdict(list)
    commands: dict[int, list[tuple[int, float, float, int]]] = defaultdict(list)
    undecodable = 0

    def on_message(schema, channel, record) -> None:
        nonlocal undecodable
        if channel.message_encoding != "msgpack":
            return
        try:
            msg = decode(record.data)
        except DecodeError:
            # Logged but invalid (a rogue's garbage, an injected NaN scan): it still counts as logged
            # if its envelope names a sender and a sequence number.
            sender, seq = envelope(record.data)
            if sender:
                seqs[sender].add(seq)
            else:
                undecodable += 1
            return
        seqs[msg.sender].add(msg.seq)
        if isinstance(msg, ProcessReport):
            published[msg.sender] = msg.published
            rejected[msg.sender] = msg.rejected
        elif isinstance(msg, RobotStatus):
            statuses.append({"robot": msg.robot, "state": msg.state, "stamp": msg.stamp, "log_ns": record.log_time})
        elif isinstance(msg, Odometry):
            odom[msg.robot].append((msg.tick, msg.v, msg.omega))
        elif isinstance(msg, VelocityCommand):
            commands[msg.robot].append((msg.tick, msg.v, msg.omega, record.log_time))

    info = read_stream(path, on_message)
    lost = {}
    for sender, seen in seqs.items():
        expected = published.get(sender, max(seen) + 1)
        missing = sorted(set(range(expected)) - seen)
        if missing:
            lost[sender] = {"count": len(missing), "first": missing[:MAX_LISTED], "reported": sender in published}
    return {"path": str(path), "complete": info.complete, "messages": info.wire_messages,
            "undecodable": undecodable, "lost": lost, "published": published, "rejected": rejected,
            "logged_by": {sender: len(seen) for sender, seen in sorted(seqs.items())}, "statuses": statuses,
            "odom": {str(k): v for k, v in odom.items()}, "commands": {str(k): v for k, v in commands.items()}}
