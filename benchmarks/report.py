"""docs/benchmarks.md holds one section per benchmark; each benchmark rewrites only its own, and only
when asked (`--write-docs`): a run to try something prints its report and leaves docs/ as it was."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

DEFAULT = Path("docs/benchmarks.md")
HEADER = (
    "# Benchmarks\n\nEvery figure here was measured by the command printed above it, on the machine it names. "
    "A `dream bench` command writes its section here only when given `--write-docs`.\n"
)


def add_docs_argument(parser: argparse.ArgumentParser, *sections: str) -> None:
    """`--write-docs [PATH]` (dest `out`): write the report as its `sections` of PATH. `--out PATH`,
    the old spelling that docs/benchmarks.md's recorded commands use, still names the file."""
    names = " and ".join(f"'{s}'" for s in sections) + (" sections" if len(sections) > 1 else " section")
    parser.add_argument(
        "--write-docs",
        "--out",
        dest="out",
        nargs="?",
        type=Path,
        const=DEFAULT,
        default=None,
        metavar="PATH",
        help=f"also write the report as the {names} of PATH (no PATH: {DEFAULT}); "
        "without it nothing under docs/ is written",
    )


def figure_path(plot: Path | None, docs: Path | None, name: str) -> Path | None:
    """Where a benchmark draws its figure: `--plot`, else beside the docs it writes, else nowhere."""
    return plot or (docs.parent / name if docs else None)


def write_section(name: str, markdown: str, path: Path = DEFAULT) -> None:
    """Replace the section `name` of `path` (or append it), leaving the other sections as they are."""
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    text = path.read_text() if path.exists() else HEADER
    block = f"{begin}\n{markdown.strip()}\n{end}"
    if begin in text and end in text:
        head, rest = text.split(begin, 1)
        text = head + block + rest.split(end, 1)[1]
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def spread(values: list[float]) -> str:
    """median [min-max] of a handful of runs."""
    return f"{np.median(values):.3g} [{min(values):.3g}-{max(values):.3g}]"
