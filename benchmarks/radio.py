"""`dream bench radio`: whole goal missions under a finite radio, against the unlimited one in the same run.

Each run is one `dream run --radio-range R` as a user starts it (world, agents, logger), judged by the
world's logged truth: whether the mission completed, how many goal visits were wasted (a goal reached
by more than one robot: groups out of reach of each other planned it twice), the energy the batteries
gave, the sim time; from the world's report the share of ticks whose radio graph was connected, and
from the agents' how many messages their radios dropped. R = 0 is the unlimited radio, the
baseline every other range is read against.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import tempfile
from pathlib import Path

import numpy as np
from tqdm import tqdm

from base.runtime import machine
from benchmarks.report import add_docs_argument, figure_path, spread, write_section
from benchmarks.system import fleet

#: one hop, nothing relayed; a mesh that forwards packets hop by hop
MODES = {"hop": "one hop", "mesh": "mesh"}


def mission(tmp: Path, robots: int, seed: int, radio: float, mode: str, allocator: str) -> dict:
    mesh = ["--radio-mesh"] if mode == "mesh" else []
    s = fleet(
        tmp, "--robots", str(robots), "--seed", str(seed), "--radio-range", str(radio), *mesh, "--allocator", allocator
    )
    reached = {int(g): rs for g, rs in s["reached_by"].items()}
    return {
        "radio_m": radio,
        "mode": mode if radio else "-",
        "robots": robots,
        "seed": seed,
        "complete": s["ended"] == "complete" and s["goals_reached"] >= s["goals_total"],
        "goals": s["goals_total"],
        "goals_covered": len(reached),
        "wasted_visits": sum(len(rs) - 1 for rs in reached.values()),
        "energy_wh": s["energy_wh"],
        "sim_time_s": s["sim_time_s"],
        "collisions": s["collisions"],
        "stranded": s["stranded"],
        "home": s["robots_home"],
        "radio_dropped": sum(r.get("radio_dropped", 0) for r in s["agent_reports"].values()),
        "connected_share": s["world"]["radio"]["connected_share"],
    }


def label(radio: float, mode: str) -> str:
    return "unlimited" if radio == 0 else f"{radio:g} m, {MODES[mode]}"


def table(rows: list[dict]) -> list[str]:
    """Per robots, range and mode: medians [min-max] over the seeds, the unlimited radio first."""
    out = [
        "| robots | radio | complete | goals covered | wasted visits | energy Wh | sim s | connected | "
        "collisions | stranded | dropped msgs |",
        "|---" * 11 + "|",
    ]
    for n in sorted({r["robots"] for r in rows}):
        base = [r["energy_wh"] for r in rows if r["robots"] == n and r["radio_m"] == 0]
        for radio, mode in sorted({(r["radio_m"], r["mode"]) for r in rows}, key=lambda v: (v[0] != 0, -v[0], v[1])):
            rs = [r for r in rows if r["robots"] == n and (r["radio_m"], r["mode"]) == (radio, mode)]
            energy = spread([r["energy_wh"] for r in rs])
            if base and radio != 0:
                energy += f" ({np.median([r['energy_wh'] for r in rs]) / np.median(base):.2f}x)"
            out.append(
                f"| {n} | {label(radio, mode)} | {sum(r['complete'] for r in rs)}/{len(rs)} | "
                f"{sum(r['goals_covered'] for r in rs)}/{sum(r['goals'] for r in rs)} | "
                f"{sum(r['wasted_visits'] for r in rs)} | {energy} | {spread([r['sim_time_s'] for r in rs])} | "
                f"{spread([r['connected_share'] for r in rs])} | {sum(r['collisions'] for r in rs)} | "
                f"{sum(r['stranded'] for r in rs)} | {spread([r['radio_dropped'] for r in rs])} |"
            )
    return out


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    panels = (
        ("energy_wh", "energy drawn (Wh), median"),
        ("wasted_visits", "wasted goal visits, mean"),
        ("connected_share", "share of ticks the links join all"),
    )
    ranges = sorted({r["radio_m"] for r in rows if r["radio_m"] > 0})
    for n in sorted({r["robots"] for r in rows}):
        for mode, style in (("hop", "o-"), ("mesh", "s--")):
            for ax, (field, title) in zip(axes, panels):
                per = [
                    [r[field] for r in rows if (r["robots"], r["radio_m"], r["mode"]) == (n, v, mode)] for v in ranges
                ]
                if all(per):
                    ys = [float(np.median(p) if field == "energy_wh" else np.mean(p)) for p in per]
                    ax.plot(ranges, ys, style, label=f"{n} robots, {MODES[mode]}")
                ax.set_title(title)
        base = [r["energy_wh"] for r in rows if r["robots"] == n and r["radio_m"] == 0]
        if base:
            axes[0].axhline(np.median(base), ls=":", color="grey")
    for ax in axes:
        ax.set_xlabel("radio range (m); dotted: unlimited")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def build_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ranges", default="0,6,4,3,2", help="radio ranges (m), comma-separated; 0: unlimited")
    parser.add_argument("--robots", default="3,5", help="team sizes, comma-separated")
    parser.add_argument("--seeds", default="0,1,2", help="layout seeds, comma-separated")
    parser.add_argument(
        "--modes", default="hop,mesh", help="hop: one hop, nothing relayed; mesh: packets forwarded hop by hop"
    )
    parser.add_argument("--allocator", default="gnn", help="goal allocator of every agent (`dream run --allocator`)")
    parser.add_argument("--json", type=Path, default=None, help="also write every run's figures here")
    parser.add_argument("--plot", type=Path, default=None, help="figures against the range (PNG)")
    add_docs_argument(parser, "radio")


def main(args: argparse.Namespace) -> int:
    command = "dream bench radio " + shlex.join(sys.argv[3:])
    modes = args.modes.split(",")
    if not set(modes) <= set(MODES):
        raise SystemExit(f"--modes: choose from {', '.join(MODES)}; got {args.modes!r}")
    grid = [
        (n, s, float(r), mode)
        for n in (int(v) for v in args.robots.split(","))
        for s in (int(v) for v in args.seeds.split(","))
        for r in args.ranges.split(",")
        for mode in (modes if float(r) > 0 else modes[:1])
    ]
    tmp = Path(tempfile.mkdtemp(prefix="dream-radio-"))
    rows = []
    for n, seed, radio, mode in tqdm(grid, desc="missions", file=sys.stderr):
        rows.append(mission(tmp, n, seed, radio, mode, args.allocator))
        if args.json:
            args.json.write_text(json.dumps({"command": command, "machine": machine(), "runs": rows}, indent=1))
    report = "\n".join(
        [
            "## Radio range",
            "",
            f"Command: `{command}`  ",
            f"Machine: {machine()}  ",
            f"Goal missions (one goal per robot, the default 10 m arena), allocator {args.allocator}, lockstep "
            "clock, realistic world; each robot hears only robots within the range, one hop or through a mesh "
            "that forwards packets hop by hop (`protocol/radio.py`). "
            "Judged by the world's logged truth. Wasted visits: goal visits beyond the first (a goal reached by "
            "two robots that planned apart). Energy: median [min-max] over the seeds, and its ratio to the "
            "unlimited radio's median. Connected: the share of ticks whose links joined all robots hop by hop.",
            "",
            *table(rows),
        ]
    )
    print(report)
    if path := figure_path(args.plot, args.out, "radio.png"):
        plot(rows, path)
    if args.out:
        write_section("radio", report, args.out)
    return 0
