"""`dream`: one command with a sub-command per tool.

Each sub-command lives in its own module with `build_parser(parser)` and `main(args) -> int`; a
verb with several objects (`dream train policy`, `dream train allocator`) has one module per
object. A module is imported only when its command runs, so `dream agent` does not pay for PyBullet
and `dream --help` starts fast; and a module's top level imports nothing heavy (torch, PyBullet,
PyBaMM, Zenoh, SciPy load in its `main`), so that `--help` and a bad value answer within a second.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Iterator
from types import ModuleType

from base.logrepeats import collapse_repeats
from base.runtime import THREAD_VARS

Entry = tuple[str, str]  # (module, one-line help)

#: name -> entry, or name -> (help, {object: entry}). In the order a new user meets them.
COMMANDS: dict[str, Entry | tuple[str, dict[str, Entry]]] = {
    "run": ("dream.run", "start the world, N agents and the logger, fly a mission, print a summary"),
    "world": ("world.process", "the world process: PyBullet physics and lidar over Zenoh"),
    "agent": ("agents.agent", "one robot's agent process: policy, tasks, watchdog"),
    "logger": ("logs.logger", "record every message of a run into an MCAP file"),
    "router": ("dream.router", "a Zenoh router, for fleets spread over several hosts"),
    "credentials": (
        "dream.secure",
        "passwords and access rules of a secure run, for a router and processes started by hand",
    ),
    "faults": ("dream.faults.command", "fault-injection scenarios: `list`, or `run SCENARIO` for a verdict"),
    "schema": ("dream.schema", "write the JSON schema of `dream run --summary`'s file (docs/summary.schema.json)"),
    "log": (
        "log tools",
        {
            "info": ("logs.info", "channels, schemas, counts and time span of an MCAP file; is it complete?"),
            "recover": ("logs.recover", "rewrite a truncated MCAP file (killed logger) as a complete one"),
            "replay": ("logs.replay", "republish a recorded run's wire messages on Zenoh, at sim-time pace or faster"),
            "plot-map": ("logs.plot_map", "PNG of a run's final shared map with every robot's path, scored"),
            "layout": ("logs.layout", "a Foxglove layout for N robots (scans, state of charge, tasks, log)"),
            "render": ("logs.render", "PNG of the arena as a run left it: the world's truth, seen from above"),
        },
    ),
    "bench": (
        "benchmarks",
        {
            "system": ("benchmarks.system", "latency, tick time, lockstep speed, real-time load, memory"),
            "scale": (
                "benchmarks.scale",
                "fleets of 1 to 64 robots, lockstep and real time: speed, late ticks, latency, PSS, start-up",
            ),
            "battery": (
                "benchmarks.battery",
                "the battery models: step cost, paced against per-tick stepping (accuracy, CPU), build after a fork",
            ),
            "energy": ("benchmarks.energy_fit", "fit the planning energy model to the batteries' draw, and test it"),
            "energy-ceiling": (
                "benchmarks.energy_ceiling",
                "how well any plan made before driving predicts the drawn Wh",
            ),
            "gaem": (
                "benchmarks.gaem",
                "the paper's table: allocation energy of random vs GNN (and more) in full missions",
            ),
            "explore": ("benchmarks.explore", "exploration missions per seed: coverage and map IoU of the shared map"),
            "radio": (
                "benchmarks.radio",
                "goal missions under a finite radio range against the unlimited one: waste, energy, connectivity",
            ),
            "slam": (
                "benchmarks.slam",
                "the same missions in the ideal world, by dead reckoning and with SLAM: ATE, IoU",
            ),
            "help": ("benchmarks.help", "how long `--help` and a rejected bad value take, as fresh processes"),
            "ablation": (
                "benchmarks.ablation",
                "RTD3 categorized vs uniform buffer vs TD3 800/600: learning curves, same budget",
            ),
        },
    ),
    "train": (
        "train a model",
        {
            "policy": ("agents.rtd3.train_cli", "train the RTD3 navigation policy"),
            "allocator": ("allocator.train", "train the GNN goal allocator"),
        },
    ),
    "eval": (
        "evaluate a model",
        {
            "policy": ("agents.rtd3.evaluate_cli", "evaluate a navigation policy on arenas it never saw"),
            "allocator": ("allocator.evaluate", "compare the allocators on random instances"),
        },
    ),
    "battery": (
        "battery tools",
        {
            "discharge": ("agents.battery_cli", "constant-current discharge of the PyBaMM battery to cut-off"),
        },
    ),
}


#: The processes a fleet runs many of side by side get one BLAS/OpenMP thread each: pools of idle
#: workers spin after every call, and N agents' pools would fight over the same few cores.
SINGLE_THREADED = ("agent", "world", "logger")


class _Formatter(argparse.ArgumentDefaultsHelpFormatter):
    """Show defaults, except the empty ones (None, False) that only add noise."""

    def _get_help_string(self, action: argparse.Action) -> str:
        if action.default is None or action.default is False:  # (not 0: a seed of 0 is a default)
            return action.help or ""
        return super()._get_help_string(action) or ""


def _listing(table: dict, prefix: str) -> str:
    rows = []
    for name, entry in table.items():
        if isinstance(entry[1], dict):
            rows += [(f"{name} {obj}", text) for obj, (_, text) in entry[1].items()]
        else:
            rows.append((name, entry[1]))
    width = max(len(r[0]) for r in rows)
    return "\n".join(f"  {prefix}{name:<{width}}  {text}" for name, text in rows)


def entries() -> Iterator[tuple[str, str, str]]:
    """Every command as (name, module, one-line help), a verb's object as `log info`: what the tests
    walk to find an option without help."""
    for name, (module_name, text) in COMMANDS.items():
        if isinstance(text, dict):
            yield from ((f"{name} {obj}", m, t) for obj, (m, t) in text.items())
        else:
            yield name, module_name, text


def parser_for(name: str, module_name: str, text: str) -> tuple[argparse.ArgumentParser, ModuleType]:
    """The command's parser and its module. The module is imported here, before anything is parsed:
    its top level must stay light (torch, PyBullet, Zenoh load in its `main`) for `--help` and a bad
    value to answer at once."""
    module = importlib.import_module(module_name)
    parser = argparse.ArgumentParser(prog=f"dream {name}", description=text, formatter_class=_Formatter)
    module.build_parser(parser)
    return parser, module


def _help(prog: str, table: dict, argv: list[str]) -> None:
    parser = argparse.ArgumentParser(
        prog=prog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="DREAM: decentralized multi-robot exploration with energy-aware goal allocation.",
        epilog=f"commands:\n{_listing(table, '')}\n\n`{prog} COMMAND --help` tells more.",
    )
    parser.add_argument("command", choices=list(table), metavar="COMMAND")
    parser.parse_args(argv)  # prints help, or a clear error for an unknown command, and exits


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0].startswith("-") or argv[0] not in COMMANDS:
        _help("dream", COMMANDS, argv[:1] or ["--help"])
    name, rest = argv[0], argv[1:]
    module_name, text = COMMANDS[name]
    if isinstance(text, dict):
        if not rest or rest[0] not in text:
            _help(f"dream {name}", {k: v for k, v in text.items()}, rest[:1] or ["--help"])
        (module_name, text), name, rest = text[rest[0]], f"{name} {rest[0]}", rest[1:]
    logging.basicConfig(
        level=os.environ.get("DREAM_LOG", "INFO"),
        format=f"%(asctime)s dream {name} %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    collapse_repeats()  # a flood of one warning (#21) reads as its first line and a count
    if name in SINGLE_THREADED:  # before the module imports numpy or torch, which read them
        for var in THREAD_VARS:
            os.environ.setdefault(var, "1")
    try:
        parser, module = parser_for(name, module_name, text)
        code = int(module.main(parser.parse_args(rest)) or 0)
        sys.stdout.flush()  # here, so that a reader gone (`| head`) is the BrokenPipeError below
        return code
    except KeyboardInterrupt:  # before the command set up its own stop (its imports, `dream run`'s start-up)
        print(f"dream {name}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # its reader has gone (`| head`): nowhere to write, nothing to say
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # or the exit's flush fails again
        return 1
    except OSError as err:
        if err.filename is None:  # not a file's fault: a bug, with its traceback
            raise
        print(f"dream {name}: {err.filename}: {err.strerror or err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
