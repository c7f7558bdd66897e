"""`dream bench help`: how long `dream ... --help` and a rejected bad value take, as a user types them.

Each command runs as a fresh process (`python -m dream.cli ...`), the way a shell starts it; the
wall time from start to exit is what a person waits for. A command that answers in about a second or
less feels immediate; one that imports torch, PyBullet or Zenoh first takes several.
"""

from __future__ import annotations

import argparse
import json
import shlex
import statistics
import subprocess
import sys
import time
from pathlib import Path

from base.runtime import machine
from benchmarks.report import add_docs_argument, write_section

#: what a user tries first, and the bad values the issue timed
COMMANDS = (
    ("--help",),
    ("run", "--help"),
    ("faults", "--help"),
    ("faults", "run", "--help"),
    ("eval", "allocator", "--help"),
    ("eval", "policy", "--help"),
    ("train", "policy", "--help"),
    ("log", "info", "--help"),
    ("bench", "system", "--help"),
    ("run", "--seed", "abc"),
    ("faults", "run", "no-such-scenario"),
)


def time_command(args: tuple[str, ...], runs: int) -> list[float]:
    """Wall seconds of `runs` fresh runs of `dream args`."""
    out = []
    for _ in range(runs):
        started = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "dream.cli", *args],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            check=False,
        )
        out.append(time.perf_counter() - started)
    return out


def build_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runs", type=int, default=5, help="fresh processes per command")
    parser.add_argument("--json", type=Path, default=None, help="also write every timing here")
    add_docs_argument(parser, "help")


def main(args: argparse.Namespace) -> int:
    command = "dream bench help " + shlex.join(sys.argv[3:])
    timed = [("dream " + " ".join(cmd), time_command(cmd, args.runs)) for cmd in COMMANDS]
    lines = [
        "## How long `--help` and a bad value take",
        "",
        f"Command: `{command}`  ",
        f"Machine: {machine()}  ",
        f"Each a fresh process, {args.runs} runs; wall seconds, median [min-max].",
        "",
        "| command | wall s |",
        "|---|---|",
        *(f"| `{name}` | {statistics.median(t):.2f} [{min(t):.2f}-{max(t):.2f}] |" for name, t in timed),
    ]
    report = "\n".join(lines)
    print(report)
    if args.json:
        rows = [{"command": name, "median_s": statistics.median(t), "times_s": t} for name, t in timed]
        args.json.write_text(json.dumps({"command": command, "machine": machine(), "rows": rows}, indent=1))
    if args.out:
        write_section("help", report, args.out)
    return 0
