"""docs/benchmarks.md holds one section per benchmark; each benchmark rewrites only its own."""

from __future__ import annotations

from pathlib import Path

import numpy as np

DEFAULT = Path("docs/benchmarks.md")
HEADER = "# Benchmarks\n\nEvery figure here was measured by the command printed above it, on the machine it names.\n"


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
