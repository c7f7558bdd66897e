"""`dream bench slam`: the same missions flown three ways in one run, scored against the world's truth.

- `ideal`: the ideal world (exact lidar and odometry, velocities that jump), the pose taken from
  the odometry: what the fleet flew before the realistic world;
- `dead-reckoning`: the realistic world (noisy lidar, drifting wheel odometry, acceleration limits),
  the odometry taken for the pose, no matching;
- `slam`: the realistic world, every scan matched to the map (`slam.Localizer`);
- `no-planner`: as `slam`, the policy driving straight for its target instead of for the waypoints of
  a route on the robot's map (`agents.planner`): what the fleet flew before the planner.

Per mission: ATE (the median over robots of each one's RMSE of estimated against true position) and
the worst final error, map IoU and coverage against the layout, mission success (exploring: the
must-show of issue 6, coverage >= 0.9, IoU >= 0.85, every robot home, no collision, none stranded;
goals: every goal truly reached, every robot home, none stranded, no collision), and the
localization's CPU per scan as the agents measured it. A plot shows one mission's true, odometry and
estimated paths.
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
from base.stats import percentiles
from benchmarks.report import DEFAULT, add_docs_argument, figure_path, spread, write_section
from benchmarks.system import fleet
from logs.stream import WIRE_ENCODING, read_stream
from protocol.identity import decode_from
from protocol.messages import DecodeError, Message, Odometry, PoseEstimate, WorldTruth

#: mode -> the `dream run` flags that fly it
MODES = {
    "ideal": ("--world", "ideal"),
    "dead-reckoning": ("--world", "realistic", "--localization", "odometry"),
    "slam": ("--world", "realistic", "--localization", "slam"),
    "no-planner": ("--world", "realistic", "--localization", "slam", "--planner", "none"),
}


def passed(s: dict) -> bool:
    """The mission's must-show, judged by the world's truth (`dream run`'s summary)."""
    everyone = s["robots_home"] == s["robots"] and s["collisions"] == 0 and s["stranded"] == 0
    if s["mission"] == "explore":
        return everyone and s["coverage"] >= 0.9 and s["map_iou"] >= 0.85
    return everyone and s["goals_reached"] == s["goals_total"]


def row(mode: str, seed: int, s: dict) -> dict:
    """One mission's figures, from its summary."""
    ates = [r["ate_m"] for r in s["per_robot"] if r["ate_m"] is not None]
    finals = [r["final_error_m"] for r in s["per_robot"] if r["final_error_m"] is not None]
    cpu = [a["localization"]["cpu_ms"].get("p50") for a in s["agent_reports"].values() if a.get("localization")]
    return {
        "mode": mode,
        "seed": seed,
        "mission": s["mission"],
        "ate_m": float(np.median(ates)) if ates else None,
        "final_error_max_m": max(finals) if finals else None,
        "map_iou": s["map_iou"],
        "coverage": s["coverage"],
        "goals": f"{s['goals_reached']}/{s['goals_total']}" if s["goals_total"] is not None else None,
        "home": f"{s['robots_home']}/{s['robots']}",
        "collisions": s["collisions"],
        "stranded": s["stranded"],
        "cpu_ms_per_scan_p50": float(np.median([c for c in cpu if c is not None])) if any(cpu) else None,
        "sim_time_s": s["sim_time_s"],
        "wall_time_s": s["wall_time_s"],
        "passed": passed(s),
        "mcap": s["mcap"],
    }


class Paths:
    """One mission's true, odometry and estimated paths, per robot, from its log."""

    KINDS: dict[str, type[Message]] = {"truth": WorldTruth, "odom": Odometry, "pose": PoseEstimate}

    def __init__(self) -> None:
        self.paths: dict[str, dict[int, list[tuple[float, float]]]] = {k: {} for k in self.KINDS}

    def on_message(self, schema, channel, record) -> None:
        kind = channel.topic.rsplit("/", 1)[-1]
        if channel.message_encoding != WIRE_ENCODING or kind not in self.KINDS:
            return
        try:
            msg: Message = decode_from(channel.topic, record.data, self.KINDS[kind])
        except DecodeError:
            return
        if isinstance(msg, WorldTruth):
            for k, (x, y) in enumerate(zip(msg.x, msg.y)):
                self.paths["truth"].setdefault(k, []).append((x, y))
        elif isinstance(msg, Odometry | PoseEstimate):
            self.paths[kind].setdefault(msg.robot, []).append((msg.x, msg.y))


def plot_paths(mcap: Path, out: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = Paths()
    read_stream(mcap, paths.on_message)
    fig, ax = plt.subplots(figsize=(6, 6))
    styles = {"truth": ("-", "true"), "odom": (":", "wheel odometry"), "pose": ("--", "SLAM estimate")}
    for kind, (style, label) in styles.items():
        for k, points in sorted(paths.paths[kind].items()):
            xy = np.array(points)
            ax.plot(xy[:, 0], xy[:, 1], style, color=f"C{k}", lw=1.2, label=f"robot {k}: {label}")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=6, loc="upper right")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)


def build_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seeds", default="0,1,2,3,4", help="layout seeds, comma-separated")
    parser.add_argument("--repeats", type=int, default=1, help="missions per seed and mode")
    parser.add_argument("--robots", type=int, default=3, help="robots per mission")
    parser.add_argument(
        "--mission",
        choices=("explore", "goals"),
        default="explore",
        help="what the fleet flies (`dream run --mission`)",
    )
    parser.add_argument("--modes", default=",".join(MODES), help=f"comma-separated, of {', '.join(MODES)}")
    parser.add_argument(
        "--max-sim-time",
        type=float,
        default=300.0,
        help="sim seconds a mission may take (a robot lost may never end it)",
    )
    parser.add_argument(
        "--plot",
        type=Path,
        default=None,
        help=f"paths of the first SLAM mission (PNG); default: slam-paths.png beside the --write-docs file "
        f"({DEFAULT.parent / 'slam-paths.png'}), none without it",
    )
    add_docs_argument(parser, "slam")
    parser.add_argument("--json", type=Path, default=None, help="also write every mission's figures here")


def main(args: argparse.Namespace) -> int:
    command = "dream bench slam " + shlex.join(sys.argv[3:])
    seeds = [int(s) for s in args.seeds.split(",")]
    modes = args.modes.split(",")
    if unknown := set(modes) - set(MODES):
        raise SystemExit(f"--modes: unknown {sorted(unknown)}; choose from {', '.join(MODES)}")
    tmp = Path(tempfile.mkdtemp(prefix="dream-slam-"))
    runs = [(seed, mode, i) for seed in seeds for i in range(args.repeats) for mode in modes]
    args.plot = figure_path(args.plot, args.out, "slam-paths.png")
    rows, plotted = [], False
    for seed, mode, i in tqdm(runs, desc="missions", file=sys.stderr):
        (where := tmp / f"{mode}-{seed}-{i}").mkdir()
        s = fleet(
            where,
            *("--mission", args.mission, "--robots", str(args.robots), "--seed", str(seed)),
            *("--max-sim-time", str(args.max_sim_time)),
            *MODES[mode],
        )
        rows.append(row(mode, seed, s))
        if mode == "slam" and args.plot and not plotted:
            plot_paths(Path(s["mcap"]), args.plot, f"dream run --mission {args.mission} --seed {seed} (slam)")
            plotted = True
    if args.json:
        args.json.write_text(json.dumps({"command": command, "machine": machine(), "runs": rows}, indent=1))
    report = markdown(command, args, rows)
    print(report)
    if args.out:
        write_section("slam", report, args.out)
    return 0 if all(r["passed"] for r in rows if r["mode"] == "slam") else 1


def markdown(command: str, args: argparse.Namespace, rows: list[dict]) -> str:
    def num(v: float | None, fmt: str = ".3f") -> str:
        return "-" if v is None else format(v, fmt)

    table = [
        "| mode | seed | ATE m (median robot) | worst final error m | map IoU | coverage | goals | home | "
        "collisions | stranded | CPU ms/scan p50 | sim s | wall s | passed |",
        "|---" * 14 + "|",
    ]
    for r in rows:
        table.append(
            f"| {r['mode']} | {r['seed']} | {num(r['ate_m'])} | {num(r['final_error_max_m'])} | {num(r['map_iou'])} | "
            f"{num(r['coverage'])} | {r['goals'] or '-'} | {r['home']} | {r['collisions']} | {r['stranded']} | "
            f"{num(r['cpu_ms_per_scan_p50'], '.2f')} | {r['sim_time_s']:.0f} | {r['wall_time_s']:.0f} | "
            f"{'yes' if r['passed'] else '**no**'} |"
        )
    lines = []
    for mode in dict.fromkeys(r["mode"] for r in rows):
        mine = [r for r in rows if r["mode"] == mode]
        ate = [r["ate_m"] for r in mine if r["ate_m"] is not None]
        iou = [r["map_iou"] for r in mine if r["map_iou"] is not None]
        cpu = [r["cpu_ms_per_scan_p50"] for r in mine if r["cpu_ms_per_scan_p50"] is not None]
        lines.append(
            f"- **{mode}**: ATE {spread(ate) if ate else '-'} m, map IoU {spread(iou) if iou else '-'}, "
            f"CPU per scan {percentiles(cpu).get('p50', '-') if cpu else '-'} ms, "
            f"passed {sum(r['passed'] for r in mine)}/{len(mine)}"
        )
    return "\n".join(
        [
            "## Localization: ideal world, dead reckoning, SLAM",
            "",
            f"Command: `{command}`  ",
            f"Machine: {machine()}  ",
            f"{args.robots} robots, mission {args.mission}, the default arena; every mode flies the same seeds in "
            "this one run. Median [min-max] over the missions of each mode:",
            "",
            *lines,
            "",
            *table,
            "",
            f"Paths of the first SLAM mission: `{args.plot}`." if args.plot else "",
        ]
    )
