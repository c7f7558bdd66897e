"""`dream log recover BROKEN.mcap FIXED.mcap`: save what a killed logger left behind."""

from __future__ import annotations

import argparse
from pathlib import Path

from logs.stream import no_record, recover


def build_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("broken", type=Path, help="a truncated MCAP file (its writer was killed)")
    parser.add_argument("fixed", type=Path, help="where to write the complete copy")


def main(args: argparse.Namespace) -> int:
    if args.fixed.resolve() == args.broken.resolve():  # opening FIXED to write would empty BROKEN first
        raise SystemExit(f"{args.fixed} is the broken file itself: name another file to write the copy to")
    info = recover(args.broken, args.fixed)
    if not info.records:
        args.fixed.unlink()
        raise SystemExit(no_record(args.broken))
    print(
        f"saved {info.messages} messages ({info.wire_messages} raw) in {len(info.channels)} channels to {args.fixed}"
        + (f" (stopped at: {info.error})" if info.error else "")
    )
    return 0
