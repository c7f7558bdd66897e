"""`dream log info PATH.mcap`: channels, schemas, counts, time span, and whether the file is complete.

Raw wire channels (msgpack, schemaless: the message type travels in each message) are counted
apart from the channels derived for Foxglove, whose schema names are printed beside them.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from logs.stream import LogInfo, read_log, recover_hint


def print_info(info: LogInfo) -> None:
    status = "complete" if info.complete else f"INCOMPLETE (no footer{': ' + info.error if info.error else ''})"
    print(f"{info.path}: {status}")
    print(
        f"{info.messages} messages in {len(info.channels)} channels over {info.duration_s:.1f} s: "
        f"{info.wire_messages} raw in {info.wire_channels} wire channels, "
        f"{info.messages - info.wire_messages} derived for Foxglove"
    )
    width = max((len(c.topic) for c in info.channels.values()), default=5)
    print(f"{'channel':<{width}}  {'messages':>8}  {'encoding':<9} schema")
    for c in sorted(info.channels.values(), key=lambda c: (not c.wire, c.topic)):
        print(f"{c.topic:<{width}}  {c.messages:>8}  {c.encoding:<9} {c.schema or '-'}")


def as_json(info: LogInfo) -> dict:
    return {
        "path": info.path,
        "complete": info.complete,
        "error": info.error,
        "messages": info.messages,
        "wire_messages": info.wire_messages,
        "wire_channels": info.wire_channels,
        "duration_s": info.duration_s,
        "metadata": info.metadata,
        "channels": [c.__dict__ for c in sorted(info.channels.values(), key=lambda c: c.topic)],
    }


def build_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", type=Path, help="an MCAP file")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")


def main(args: argparse.Namespace) -> int:
    info = read_log(args.path)
    if args.json:
        json.dump(as_json(info), sys.stdout, indent=2)
        print()
    else:
        print_info(info)
    if not info.complete:  # on stderr too: a table piped elsewhere must not hide it
        print(f"dream log info: {recover_hint(info)}", file=sys.stderr)
    return 0 if info.complete else 1
