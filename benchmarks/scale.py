"""`dream bench scale`: how the fleet scales with its size, from 1 robot to 64, on this machine.

For every fleet size N (the arena grown with N, so that the layout's density stays as at 8 robots in
10 m) and clock (lockstep, realtime), whole `dream run` missions with DFN batteries, as a user starts
them: sim speed, late ticks, scan -> command latency beside the raw Zenoh round trip measured just
before each mission (two processes, loopback), PSS per agent and the time from the command to every
agent live. One JSON row per (N, clock), the medians over `--runs` missions with their spreads, and a
plot of each figure against N.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import tempfile
from pathlib import Path

import numpy as np

from base.options import bounded
from base.runtime import machine
from benchmarks.report import add_docs_argument, figure_path, spread, write_section
from benchmarks.system import fleet, zenoh_round_trip

SIZES = (1, 2, 3, 4, 8, 16, 32, 64)  # (3: the paper's team, and the latency target's)
CLOCKS = ("lockstep", "realtime")
COLORS = {"lockstep": "tab:blue", "realtime": "tab:green"}  # the same in every panel
#: How the fleet is run: as `dream run` does by default, and as it did before the fork server and the
#: battery's own pace (`--baseline` runs each row both ways, side by side).
SETUPS = {"fork, paced battery": ("fork", 1.0), "exec, battery every tick": ("exec", 0.0)}
#: The figures of a row, each the median over the row's runs (and, under `runs`, every run's).
FIGURES = ("sim_speed", "late_share", "scan_command_p99_ms", "raw_rtt_p99_ms", "pss_mb", "startup_s")


def arena_for(robots: int) -> float:
    """10 m up to 8 robots, then grown so that the area per robot stays as 8 robots' in 10 m."""
    return max(10.0, round(10.0 * math.sqrt(robots / 8), 1))


def one_mission(tmp: Path, robots: int, clock: str, seed: int, setup: str, args: argparse.Namespace) -> dict:
    """One mission's figures (and whether it completed), from its summary."""
    rtt = zenoh_round_trip(pings=500)
    spawn, interval = SETUPS[setup]
    flags = ["--robots", str(robots), "--arena", str(arena_for(robots)), "--clock", clock, "--seed", str(seed)]
    flags += ["--battery-model", "dfn", "--battery-interval", str(interval), "--spawn", spawn]
    flags += ["--max-sim-time", str(args.max_sim_time)]
    s = fleet(tmp, *flags, wall_limit=args.wall_limit)
    world = s["world"]
    reports = s["agent_reports"].values()
    stages = [r["cpu"]["ms_per_tick"] for r in reports]
    threads = [r["cpu"]["threads_s"] for r in reports]
    ticks = [max(1, r["cpu"]["ticks"]) for r in reports]
    return {
        "sim_speed": s["sim_time_s"] / max(1e-9, world["wall_s"]),
        "late_share": world["late_ticks"] / max(1, world["ticks"]) if clock == "realtime" else None,
        "scan_command_p99_ms": world["scan_to_command_ms"]["p99"],
        "raw_rtt_p99_ms": rtt["p99_ms"],
        "pss_mb": s["processes"]["agent_pss_mb"]["p50"],
        "startup_s": s["processes"]["fleet_up_s"],
        "complete": s["ended"] == "complete" and s["robots_home"] == robots and s["collisions"] == 0,
        # CPU ms per tick: each stage of an agent's step (median over the agents), and of the world's tick
        "agent_cpu_ms": {k: float(np.median([st.get(k, 0.0) for st in stages])) for k in sorted(set().union(*stages))},
        "world_cpu_ms": world["cpu"]["ms_per_tick"],
        # CPU ms per tick of an agent's main thread (its loop), and of all its others (Zenoh's runtime:
        # decoding and delivering what it receives), start-up included; median over the agents
        "agent_main_ms": float(np.median([1e3 * t.get("main", 0.0) / n for t, n in zip(threads, ticks, strict=True)])),
        "agent_other_threads_ms": float(
            np.median([1e3 * (sum(t.values()) - t.get("main", 0.0)) / n for t, n in zip(threads, ticks, strict=True)])
        ),
    }


def row(robots: int, clock: str, setup: str, runs: list[dict]) -> dict:
    """The row of one (N, clock, setup): medians over its runs; `complete` only if every run completed."""
    out: dict = {"robots": robots, "clock": clock, "setup": setup, "arena_m": arena_for(robots)}
    for name in FIGURES:
        values = [r[name] for r in runs if r[name] is not None]
        out[name] = float(np.median(values)) if values else None
    out["complete"] = all(r["complete"] for r in runs)
    out["runs"] = runs
    return out


def measure(args: argparse.Namespace) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="dream-bench-scale-"))
    rows: list[dict] = []
    results = {"machine": machine(), "command": "dream bench scale " + shlex.join(sys.argv[3:]), "rows": rows}
    for robots in args.robots:
        for clock in args.clocks:
            for setup in list(SETUPS)[: 2 if args.baseline else 1]:
                runs = []
                for seed in range(args.runs):
                    print(f"{robots} robots, {clock}, {setup}, seed {seed} ...", file=sys.stderr, flush=True)
                    runs.append(one_mission(tmp, robots, clock, seed, setup, args))
                rows.append(row(robots, clock, setup, runs))
                if args.json:  # as it goes: a long invocation cut short keeps what it measured
                    args.json.write_text(json.dumps(results, indent=2))
    return results


def cell(values: list[float | None], fmt: str) -> str:
    present = [v for v in values if v is not None]
    if not present:
        return "-"
    if len(present) == 1:
        return format(present[0], fmt)
    return spread(present)


def markdown(r: dict) -> str:
    lines = [
        "## Scale",
        "",
        f"Command: `{r['command']}`  ",
        f"Machine: {r['machine']}  ",
        "Whole `dream run` missions with DFN batteries, the arena grown with N; median [min-max] over the "
        "runs (seeds 0, 1, ...). Start-up: from the command to every agent live. Raw round trip: two "
        "processes ping-ponging 200 B over Zenoh on loopback, measured just before each mission.",
        "",
        "| robots | arena m | clock | setup | sim s per wall s | late ticks | scan -> command p99 ms | raw RTT p99 ms "
        "| p99 ratio | PSS per agent MB | start-up s | complete |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for w in r["rows"]:
        runs = w["runs"]
        late = [None if x["late_share"] is None else 100 * x["late_share"] for x in runs]
        ratio = [x["scan_command_p99_ms"] / x["raw_rtt_p99_ms"] for x in runs]
        done = sum(x["complete"] for x in runs)
        lines.append(
            f"| {w['robots']} | {w['arena_m']:g} | {w['clock']} | {w['setup']} | {cell([x['sim_speed'] for x in runs], '.2f')} | "
            f"{cell(late, '.2f')}{' %' if late[0] is not None else ''} | "
            f"{cell([x['scan_command_p99_ms'] for x in runs], '.1f')} | {cell([x['raw_rtt_p99_ms'] for x in runs], '.3f')} | "
            f"{cell(ratio, '.0f')}x | {cell([x['pss_mb'] for x in runs], '.0f')} | "
            f"{cell([x['startup_s'] for x in runs], '.1f')} | {done}/{len(runs)} |"
        )
    lines += [
        "",
        "### Where a tick's CPU goes (ms per tick; first run of each row)",
        "",
        "The agent's stages are its step (`base.cpu.StageClock`, median over the agents; message decoding "
        "happens on the Zenoh threads, outside them); the world's are its tick.",
        "",
    ]
    agent = sorted({k for w in r["rows"] for k in w["runs"][0]["agent_cpu_ms"]})
    world = sorted({k for w in r["rows"] for k in w["runs"][0]["world_cpu_ms"]})
    lines += [
        "| robots | clock | setup | "
        + " | ".join(f"agent {k}" for k in agent)
        + " | agent total | agent main thread | agent other threads | "
        + " | ".join(f"world {k}" for k in world)
        + " |",
        "|---|---|---|" + "---|" * (len(agent) + 3 + len(world)),
    ]
    for w in r["rows"]:
        a, wd = w["runs"][0]["agent_cpu_ms"], w["runs"][0]["world_cpu_ms"]
        lines.append(
            f"| {w['robots']} | {w['clock']} | {w['setup']} | "
            + " | ".join(f"{a.get(k, 0):.2f}" for k in agent)
            + f" | {sum(a.values()):.2f} | {w['runs'][0]['agent_main_ms']:.2f} | "
            + f"{w['runs'][0]['agent_other_threads_ms']:.2f} | "
            + " | ".join(f"{wd.get(k, 0):.2f}" for k in world)
            + " |"
        )
    return "\n".join(lines) + "\n"


def plot(r: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [
        ("sim_speed", "sim s per wall s", True),
        ("late_share", "late ticks (share)", False),
        ("scan_command_p99_ms", "scan -> command p99 (ms)", True),
        ("pss_mb", "PSS per agent (MB)", False),
        ("startup_s", "start-up (s)", False),
    ]
    fig, axes = plt.subplots(1, len(panels), figsize=(4 * len(panels), 3.6))
    for ax, (name, label, log) in zip(axes, panels, strict=True):
        for clock in CLOCKS:
            for setup, style in zip(SETUPS, ("o-", "s--"), strict=True):
                rows = [w for w in r["rows"] if (w["clock"], w["setup"]) == (clock, setup) and w[name] is not None]
                rows = [w for w in rows if w[name] > 0 or not log]  # (a run that measured none: 0)
                if rows:
                    legend = clock if setup == next(iter(SETUPS)) else f"{clock}, {setup}"
                    xs, ys = [w["robots"] for w in rows], [w[name] for w in rows]
                    ax.plot(xs, ys, style, color=COLORS[clock], label=legend)
        if name == "scan_command_p99_ms":
            rows = [w for w in r["rows"] if w["raw_rtt_p99_ms"] is not None]
            ax.plot([w["robots"] for w in rows], [w["raw_rtt_p99_ms"] for w in rows], "k:", label="raw RTT p99")
        ax.set_xscale("log", base=2)
        if log:
            ax.set_yscale("log")
        ax.set_xlabel("robots")
        ax.set_title(label, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"dream bench scale ({r['machine']})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def sizes(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected robot counts separated by commas, got {text!r}") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"robot counts must be >= 1, got {text!r}")
    return values


def clocks(text: str) -> list[str]:
    values = text.split(",")
    if not values or any(v not in CLOCKS for v in values):
        raise argparse.ArgumentTypeError(f"clocks are {','.join(CLOCKS)}; got {text!r}")
    return values


def build_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robots", type=sizes, default=",".join(map(str, SIZES)), help="fleet sizes")
    parser.add_argument("--clocks", type=clocks, default=",".join(CLOCKS), help="lockstep and/or realtime")
    parser.add_argument("--runs", type=bounded(int, 1), default=3, help="missions per (size, clock), seeds 0..")
    parser.add_argument(
        "--max-sim-time", type=bounded(float, 0, strict=True), default=300.0, help="end a mission after this (s)"
    )
    parser.add_argument(
        "--wall-limit",
        type=bounded(float, 0, strict=True),
        default=900.0,
        help="interrupt a mission after this many wall seconds (its figures stand; it is not complete)",
    )
    parser.add_argument(
        "--baseline",
        action="store_true",
        help="run every row also as before the fork server and the battery's own pace "
        "(`--spawn exec --battery-interval 0`), side by side",
    )
    parser.add_argument("--json", type=Path, default=None, help="write the rows as JSON here")
    parser.add_argument("--plot", type=Path, default=None, help="draw each figure against N here (PNG)")
    add_docs_argument(parser, "scale")


def main(args: argparse.Namespace) -> int:
    results = measure(args)
    report = markdown(results)
    print(report)
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    if path := figure_path(args.plot, args.out, "scale.png"):
        plot(results, path)
    if args.out:
        write_section("scale", report, args.out)
    return 0
