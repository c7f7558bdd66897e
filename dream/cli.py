"""`dream`: one command with a sub-command per tool.

Each sub-command lives in its own module with `build_parser(parser)` and `main(args) -> int`. The
module is imported only when its command runs, so `dream agent` does not pay for PyBullet and
`dream --help` starts fast.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

#: name -> (module, one-line help). Keep in the order a new user meets them.
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("dream.fleet", "start the world, N agents and the logger, fly a mission, print a summary"),
    "world": ("world.process", "the world process: PyBullet physics and lidar over Zenoh"),
    "agent": ("agents.agent", "one robot's agent process: policy, tasks, watchdog"),
    "logger": ("logs.logger", "record every message of a run into an MCAP file"),
    "router": ("dream.router", "a Zenoh router, for fleets spread over several hosts"),
    "bench": ("dream.bench", "benchmarks (`dream bench system`)"),
}


def _top_parser() -> argparse.ArgumentParser:
    width = max(map(len, COMMANDS))
    listing = "\n".join(f"  {name:<{width}}  {text}" for name, (_, text) in COMMANDS.items())
    parser = argparse.ArgumentParser(
        prog="dream", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="DREAM: decentralized multi-robot exploration with energy-aware allocation.",
        epilog=f"commands:\n{listing}\n\n`dream COMMAND --help` tells more.")
    parser.add_argument("command", choices=list(COMMANDS), metavar="COMMAND", help="one of the commands below")
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    top = _top_parser()
    if not argv or argv[0].startswith("-"):
        top.parse_args(argv or ["--help"])
        return 0
    if argv[0] not in COMMANDS:
        top.parse_args(argv[:1])  # prints a clear error and exits 2
    name = argv[0]
    logging.basicConfig(level=os.environ.get("DREAM_LOG", "INFO"),
                        format=f"%(asctime)s {name} %(levelname)s %(message)s", stream=sys.stderr)
    module = importlib.import_module(COMMANDS[name][0])
    parser = argparse.ArgumentParser(prog=f"dream {name}", description=COMMANDS[name][1],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    module.build_parser(parser)
    args = parser.parse_args(argv[1:])
    return int(module.main(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
