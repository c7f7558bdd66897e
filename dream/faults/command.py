"""`dream faults`'s command line, apart from the runner: the runner imports the whole fleet (Zenoh,
the agents' allocation), and `dream faults run --help` or a bad option must answer before that loads.
"""

from __future__ import annotations

import argparse
import textwrap
from pathlib import Path

#: The built-in scenarios, one TOML file each (`dream.faults.runner`'s docstring describes them).
SCENARIOS = Path(__file__).resolve().parent / "scenarios"


def scenario_names() -> list[str]:
    """The built-in scenarios' names, sorted by name (a path sorts `kill-router-hosts.toml` first)."""
    return sorted(p.stem for p in SCENARIOS.glob("*.toml"))


def build_parser(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="verb", required=True, metavar="VERB")
    sub.add_parser("list", help="the built-in scenarios")
    every = sub.add_parser("all", help="run every built-in scenario and write the reliability report")
    every.add_argument("--out", type=Path, default=Path("docs/reliability.md"), help="markdown report")
    every.add_argument("--json", type=Path, default=None, help="write every record here")
    every.add_argument(
        "--seeds",
        type=int,
        default=1,
        help="fly each scenario on layout seeds 0 .. N-1 (1: once, on the scenario's own seed)",
    )
    every.add_argument(
        "--nemesis", type=int, default=0, metavar="K", help="also fly K nemesis missions (3 faults each)"
    )
    every.add_argument("--scenarios", default=None, help="only these, comma-separated")
    every.add_argument("--quiet", action="store_true", help="no progress bar")
    names = textwrap.fill(
        ", ".join(scenario_names()), 78, initial_indent="  ", subsequent_indent="  ", break_on_hyphens=False
    )
    run = sub.add_parser(
        "run",
        help="run one scenario and print its verdict",
        formatter_class=argparse.RawDescriptionHelpFormatter,  # the names' lines as they are
        epilog=f"built-in scenarios (`dream faults list` says what each does):\n{names}",
    )
    run.add_argument("scenario", help="a built-in scenario's name (below) or a TOML file")
    run.add_argument("--seed", type=int, default=None, help="layout seed (default: the scenario's)")
    run.add_argument("--json", type=Path, default=None, help="write the whole record and verdict here")
    run.add_argument("--out", type=Path, default=None, help="MCAP file of the run (default: a temporary one)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument(
        "--control",
        action="store_true",
        help="fly the scenario's negative control: its handling switched off, the verdict must fail",
    )
    nemesis = sub.add_parser("nemesis", help="missions with random faults from the library, judged by the truth")
    nemesis.add_argument("--seeds", type=int, default=20, help="how many missions (layout seeds 0 .. K-1)")
    nemesis.add_argument("--first-seed", type=int, default=0, help="the first layout seed")
    nemesis.add_argument("--faults", type=int, default=3, help="faults per mission")
    nemesis.add_argument("--json", type=Path, default=None, help="write {missions, passed, total} here")
    nemesis.add_argument("--quiet", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    from dream.faults import runner  # here: the fleet loads once the command line is parsed

    return runner.main(args)
