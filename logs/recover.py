"""`dream log recover BROKEN.mcap FIXED.mcap`: save what a killed logger left behind."""

from __future__ import annotations

import argparse
from pathlib import Path

from logs.stream import recover


def build_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("broken", type=Path, help="a truncated MCAP file (its writer was killed)")
    parser.add_argument("fixed", type=Path, help="where to write the complete copy")


def main(args: argparse.Namespace) -> int:
    info = recover(args.broken, args.fixed)
    print(
        f"saved {info.messages} messages ({info.wire_messages} raw) in {len(info.channels)} channels to {args.fixed}"
        + (f" (stopped at: {info.error})" if info.error else "")
    )
    return 0
