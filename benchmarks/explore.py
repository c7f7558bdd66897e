"""`dream bench explore`: exploration missions of whole fleets, one per seed, scored against the world.

Each seed is one `dream run --mission explore` as a user starts it (world, agents with their PyBaMM
batteries and maps, logger). Reported per seed: the shared map's `coverage` and `map_iou`, whether
every robot got home without a collision or an empty battery, how long it took; and the map of the
first seed as a PNG.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import tempfile
from pathlib import Path

from tqdm import tqdm

from agents.agent import DEFAULT_POLICY, POLICIES
from base.runtime import machine
from benchmarks.report import DEFAULT, add_docs_argument, figure_path, spread, write_section
from benchmarks.system import fleet
from logs.plot_map import Replayed, plot
from logs.stream import read_stream

TARGET = {"coverage": 0.90, "map_iou": 0.85}  # issue 6's must-show


def passed(s: dict) -> bool:
    return (
        s["coverage"] >= TARGET["coverage"]
        and s["map_iou"] >= TARGET["map_iou"]
        and s["robots_home"] == s["robots"]
        and s["collisions"] == 0
        and s["stranded"] == 0
    )


def build_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seeds", default="0,1,2,3,4", help="layout seeds, comma-separated")
    parser.add_argument("--robots", type=int, default=3, help="robots per mission")
    parser.add_argument("--policy", choices=POLICIES, default=DEFAULT_POLICY, help="navigation policy of every agent")
    parser.add_argument("--allocator", default="gnn", help="goal allocator of every agent (`dream run --allocator`)")
    parser.add_argument(
        "--radio-range", type=float, default=0.0, help="how far the robots' radios reach (m); 0: unlimited"
    )
    parser.add_argument(
        "--plot",
        type=Path,
        default=None,
        help=f"map of the first seed (PNG); default: explore-map.png beside the --write-docs file "
        f"({DEFAULT.parent / 'explore-map.png'}), none without it",
    )
    add_docs_argument(parser, "explore", "explore-radio")
    parser.add_argument("--json", type=Path, default=None, help="also write every summary's key figures here")


def main(args: argparse.Namespace) -> int:
    command = "dream bench explore " + shlex.join(sys.argv[3:])
    seeds = [int(s) for s in args.seeds.split(",")]
    tmp = Path(tempfile.mkdtemp(prefix="dream-explore-"))
    figure = figure_path(args.plot, args.out, "explore-radio-map.png" if args.radio_range else "explore-map.png")
    rows = []
    for i, seed in enumerate(tqdm(seeds, desc="missions", file=sys.stderr)):
        s = fleet(
            tmp,
            "--mission",
            "explore",
            "--robots",
            str(args.robots),
            "--seed",
            str(seed),
            "--policy",
            args.policy,
            "--allocator",
            args.allocator,
            "--radio-range",
            str(args.radio_range),
        )
        if i == 0 and figure:
            run = Replayed()
            read_stream(Path(s["mcap"]), run.on_message)
            radio = f" --radio-range {args.radio_range:g}" if args.radio_range else ""
            plot(run, figure, f"dream run --mission explore --robots {args.robots} --seed {seed}{radio}")
        rows.append(
            {
                "seed": seed,
                **{
                    k: s[k]
                    for k in (
                        "coverage",
                        "map_iou",
                        "robots_home",
                        "robots",
                        "collisions",
                        "stranded",
                        "goals_reached",
                        "goals_dropped",
                        "sim_time_s",
                        "wall_time_s",
                        "energy_wh",
                    )
                },
                "rounds": s["allocation"]["rounds"],
                "passed": passed(s),
            }
        )
    if args.json:
        args.json.write_text(json.dumps({"command": command, "machine": machine(), "runs": rows}, indent=1))
    table = [
        "| seed | coverage | map IoU | home | collisions | stranded | goals reached (dropped) | "
        "allocation rounds | sim s | wall s | Wh | passed |",
        "|---" * 12 + "|",
    ]
    for r in rows:
        table.append(
            f"| {r['seed']} | {r['coverage']:.3f} | {r['map_iou']:.3f} | {r['robots_home']}/{r['robots']} | "
            f"{r['collisions']} | {r['stranded']} | {r['goals_reached']} ({r['goals_dropped']}) | "
            f"{r['rounds']} | {r['sim_time_s']:.0f} | {r['wall_time_s']:.0f} | {r['energy_wh']:.2f} | "
            f"{'yes' if r['passed'] else '**no**'} |"
        )
    report = "\n".join(
        [
            "## Exploration missions" + (f" with a {args.radio_range:g} m radio" if args.radio_range else ""),
            "",
            f"Command: `{command}`  ",
            f"Machine: {machine()}  ",
            f"{args.robots} robots, policy {args.policy}, allocator {args.allocator}, "
            + (f"radio range {args.radio_range:g} m, " if args.radio_range else "")
            + "the default arena (10 m, "
            "6 obstacles), DFN batteries, full charge. Target (issue 6): coverage >= 0.90, map IoU >= 0.85, every "
            "robot home, no collision, none stranded.",
            "",
            *table,
            "",
            f"Median [min-max] over {len(rows)} seeds: coverage {spread([r['coverage'] for r in rows])}, map IoU "
            f"{spread([r['map_iou'] for r in rows])}, sim time {spread([r['sim_time_s'] for r in rows])} s, wall time "
            f"{spread([r['wall_time_s'] for r in rows])} s. Passed: {sum(r['passed'] for r in rows)}/{len(rows)}."
            + (f" Map of seed {seeds[0]}: `{figure}`." if figure else ""),
        ]
    )
    print(report)
    if args.out:
        write_section("explore-radio" if args.radio_range else "explore", report, args.out)
    return 0 if all(r["passed"] for r in rows) else 1
