"""`dream schema`: write the JSON schema of a run's summary (`dream run --summary`), made from its
dataclasses; the test suite checks the one in docs/ is what the code makes."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from base.schema import json_schema

DEFAULT_OUT = Path("docs/summary.schema.json")


def summary_schema() -> str:
    """The schema as the file holds it."""
    from dream.summary import RunSummary  # here: the summary's types import the agents (`--help` stays fast)

    return json.dumps(json_schema(RunSummary), indent=2, sort_keys=True) + "\n"


def build_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="write the schema here")


def main(args: argparse.Namespace) -> int:
    args.out.write_text(summary_schema())
    print(f"wrote {args.out}")
    return 0
