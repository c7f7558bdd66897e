"""Command-line options, each spelled once: a dataclass of them (`Options`) adds its own arguments to
a parser, builds itself from what was parsed, and writes the flags that give another process the
same options. `dream run` composes the options of the processes it starts (`dream.config`) and
writes each child's command line from them, as `protocol.session.ZenohOptions` does for Zenoh's.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Self


def option(
    default: Any,
    help: str,
    *,
    choices: Sequence[str] | None = None,
    type: Callable[[str], Any] | None = None,
    metavar: str | None = None,
    required: bool = False,
    flag: str | None = None,
) -> Any:
    """A field of an `Options` dataclass: its default and its help; its choices; the type of its
    value where the default does not tell (None, a list: a flag given once per value), or checks it
    (`bounded`). A bool is a switch, off by default. A `required` option is always written. `flag`:
    the option's flag where it is not the field's name (a name that another part already holds)."""
    if isinstance(default, bool) and default:
        raise ValueError("a switch is off by default")
    meta = {"help": help, "choices": choices, "type": type, "metavar": metavar, "required": required, "flag": flag}
    if isinstance(default, list):
        return dataclasses.field(default_factory=lambda: list(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def bounded(kind: Callable[[str], Any], low: float, strict: bool = False) -> Callable[[str], Any]:
    """An option's type: a finite number of `kind` over `low` (`strict`) or at least `low`."""

    def parse(text: str) -> Any:
        value = kind(text)
        if not math.isfinite(value) or value < low or strict and value == low:
            raise argparse.ArgumentTypeError(f"expected a number {'>' if strict else '>='} {low:g}, got {text}")
        return value

    parse.__name__ = kind.__name__  # argparse names it in "invalid int value"
    return parse


def _default(f: dataclasses.Field) -> Any:
    return f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default


def flag(f: dataclasses.Field) -> str:
    return f.metadata.get("flag") or "--" + f.name.replace("_", "-")


class Options:
    """Mixin of a dataclass whose fields are all made by `option`."""

    __dataclass_fields__: ClassVar[dict[str, dataclasses.Field[Any]]]

    @classmethod
    def add_arguments(
        cls, parser: argparse.ArgumentParser | argparse._ArgumentGroup, only: Sequence[str] | None = None
    ) -> None:
        """Add the options (`only` those named) to `parser`."""
        for f in dataclasses.fields(cls):
            if only is not None and f.name not in only:
                continue
            meta, default = f.metadata, _default(f)
            kw: dict[str, Any] = {"dest": f.name, "help": meta["help"]}
            if meta["metavar"]:
                kw["metavar"] = meta["metavar"]
            if meta["required"]:
                kw["required"] = True
            if isinstance(default, bool):
                kw["action"] = "store_true"
            elif isinstance(default, list):
                kw.update(action="append", default=[], choices=meta["choices"], type=meta["type"] or str)
            else:
                kw.update(default=default, choices=meta["choices"], type=meta["type"] or type(default))
            parser.add_argument(flag(f), **kw)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Self:
        """The options parsed into `args` (defaults for those it lacks)."""
        return cls(**{f.name: getattr(args, f.name) for f in dataclasses.fields(cls) if hasattr(args, f.name)})

    def argv(self) -> list[str]:
        """The flags that give another process these options: those that differ from their default."""
        out: list[str] = []
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value == _default(f) and not f.metadata["required"]:
                continue
            if isinstance(value, bool):
                out.append(flag(f))
            elif isinstance(value, list):
                for v in value:
                    out += [flag(f), str(v)]
            else:
                out += [flag(f), str(value)]
        return out


@dataclass
class ProcessOptions(Options):
    """What every process of a run is started with besides its Zenoh options."""

    run: str = option("default", "run id: the key prefix is dream/<run>")
