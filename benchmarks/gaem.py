"""`dream bench gaem`: the paper's table of allocation energy, from full fleet missions.

For each environment (a layout seed: obstacles, starts, goals, docks placed apart) and each run (its
own random states of charge and random-allocator draws), one whole mission per allocator: world,
agents with their PyBaMM batteries, logger, the agents allocating among themselves. The energy of
a run is counted twice: by the planning model, over the journeys of the first agreed assignment
(the paper's units and the fitted Wh), and by the batteries (the Wh each robot drew until it was
home, or until the end if it never got there). GAEM epsilon = (E_random - E_method) / E_random, from
the mean energies of an environment, as in the paper.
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

from allocator.energy import EnergyModel, fitted_model, paper_model
from base.runtime import machine
from benchmarks.report import DEFAULT, add_docs_argument, figure_path, write_section
from benchmarks.system import fleet
from world.scenario import generate

METHODS = ("random", "gnn", "optimal", "auction")
SOC_RANGE = (0.5, 1.0)


def planned_energy(summary: dict, model: EnergyModel) -> float:
    """The model's energy of the first agreed assignment: each robot start -> goal -> dock."""
    spec = generate(summary["robots"], summary["seed"], arena=10.0, docks="apart")
    total = 0.0
    for robot, (goal, dock) in summary["allocation"]["first_assignment"].items():
        start = spec.starts[int(robot)]
        points = [] if goal is None else [(spec.goals[goal].x, spec.goals[goal].y)]
        points.append((spec.homes[dock].x, spec.homes[dock].y))
        total += model.journey(start.x, start.y, start.yaw, points)
    return total


def drawn_energy(summary: dict) -> float:
    """Wh the batteries drew for the journeys: up to each robot's arrival home (or the end)."""
    return sum(
        (r["journey"] or {}).get("energy_wh", r["energy_wh"]) if r["home"] else r["energy_wh"]
        for r in summary["per_robot"]
    )


def run(args: argparse.Namespace) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="dream-gaem-"))
    paper, fitted = paper_model(), fitted_model()
    rows = []
    jobs = [(env, r, m) for env in range(args.envs) for r in range(args.runs) for m in args.methods]
    for env, r, method in tqdm(jobs, desc="missions", unit="mission", file=sys.stderr):
        soc = np.random.default_rng([env, r, 0x6AE]).uniform(*SOC_RANGE, args.robots)
        s = fleet(
            tmp,
            "--robots",
            str(args.robots),
            "--seed",
            str(env),
            "--docks",
            "apart",
            "--allocator",
            method,
            "--alloc-seed",
            str(r),
            "--soc",
            ",".join(f"{v:.3f}" for v in soc),
            "--battery-model",
            args.battery_model,
        )
        rows.append(
            {
                "env": env,
                "run": r,
                "method": method,
                "complete": s["goals_reached"] == s["goals_total"] and s["robots_home"] == s["robots"],
                "stranded": s["stranded"],
                "collisions": s["collisions"],
                "planned_paper": planned_energy(s, paper),
                "planned_wh": planned_energy(s, fitted),
                "drawn_wh": drawn_energy(s),
                "sim_time_s": s["sim_time_s"],
                "agreed_ms": s["allocation"]["first_agreed_ms"]["p99"],
            }
        )
    return {
        "machine": machine(),
        "command": "dream bench gaem " + shlex.join(sys.argv[3:]),
        "robots": args.robots,
        "battery_model": args.battery_model,
        "runs": rows,
    }


def table(result: dict) -> dict[int, dict[str, dict[str, float]]]:
    """env -> method -> mean energies (and counts) over the runs."""
    out: dict[int, dict[str, dict[str, float]]] = {}
    for row in result["runs"]:
        cell = out.setdefault(row["env"], {}).setdefault(
            row["method"],
            {"n": 0, "complete": 0, "stranded": 0, "planned_paper": 0.0, "planned_wh": 0.0, "drawn_wh": 0.0},
        )
        cell["n"] += 1
        cell["complete"] += row["complete"]
        cell["stranded"] += row["stranded"]
        for k in ("planned_paper", "planned_wh", "drawn_wh"):
            cell[k] += row[k]
    for methods in out.values():
        for cell in methods.values():
            for k in ("planned_paper", "planned_wh", "drawn_wh"):
                cell[k] /= cell["n"]
    return out


def epsilon(cells: dict[str, dict[str, float]], method: str, key: str) -> float:
    return 100 * (cells["random"][key] - cells[method][key]) / cells["random"][key]


def markdown(result: dict, plot: Path | None) -> str:
    t = table(result)
    others = [m for m in METHODS if m not in ("random", "gnn") and any(m in c for c in t.values())]
    lines = [
        "## GAEM: allocation energy in full missions (the paper's table)",
        "",
        f"Command: `{result['command']}`  ",
        f"Machine: {result['machine']}  ",
        f"{result['robots']} robots, docks placed apart, {result['battery_model'].upper()} batteries, states of "
        f"charge uniform in {SOC_RANGE[0]}-{SOC_RANGE[1]} per run. Planned: Wh by the fitted energy model the agents "
        "planned with, over the first agreed assignment (the paper's units are in the JSON as `planned_paper`). "
        "Drawn: Wh from the PyBaMM batteries until each robot was home. "
        "epsilon = (E_random - E) / E_random from the means of each environment.",
        "",
    ]
    header = (
        ["Env", "Avg Wh random (planned)", "Avg Wh GNN (planned)", "epsilon GNN %"]
        + [f"epsilon {m} %" for m in others]
        + ["Avg Wh random (drawn)", "Avg Wh GNN (drawn)", "epsilon GNN drawn %"]
        + [f"epsilon {m} drawn %" for m in others]
        + ["complete / stranded: random ; GNN"]
    )
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for env, cells in sorted(t.items()):
        r, g = cells["random"], cells["gnn"]
        row = (
            [str(env), f"{r['planned_wh']:.3f}", f"{g['planned_wh']:.3f}", f"{epsilon(cells, 'gnn', 'planned_wh'):.1f}"]
            + [f"{epsilon(cells, m, 'planned_wh'):.1f}" for m in others]
            + [f"{r['drawn_wh']:.3f}", f"{g['drawn_wh']:.3f}", f"{epsilon(cells, 'gnn', 'drawn_wh'):.1f}"]
            + [f"{epsilon(cells, m, 'drawn_wh'):.1f}" for m in others]
            + [f"{r['complete']}/{r['n']}, {r['stranded']} ; {g['complete']}/{g['n']}, {g['stranded']}"]
        )
        lines.append("| " + " | ".join(row) + " |")
    lines.append("")
    for key, what in (("planned_wh", "planned"), ("drawn_wh", "drawn")):
        for m in ["gnn"] + others:
            eps = [epsilon(c, m, key) for c in t.values()]
            lines.append(
                f"- {m} epsilon ({what}): {np.median(eps):.1f} % median over the environments "
                f"[{min(eps):.1f} to {max(eps):.1f}]"
            )
    lines += ["", "The paper reports 21-25 % for its GNN in its 5 environments.", ""]
    if result.get("remarks"):
        lines += [f"Remarks: {result['remarks']}", ""]
    if plot:
        lines += [f"![GAEM bar plot]({plot.name})", ""]
    return "\n".join(lines)


def bar_plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = table(result)
    envs = sorted(t)
    methods = [m for m in METHODS if all(m in t[e] for e in envs)]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    width = 0.8 / len(methods)
    for ax, key, label in (
        (axes[0], "planned_wh", "planned energy (Wh, fitted model)"),
        (axes[1], "drawn_wh", "drawn by the batteries (Wh)"),
    ):
        for i, m in enumerate(methods):
            ax.bar(np.arange(len(envs)) + i * width, [t[e][m][key] for e in envs], width, label=m)
        ax.set_xticks(np.arange(len(envs)) + width * (len(methods) - 1) / 2, [f"env {e}" for e in envs])
        ax.set_ylabel(label)
    axes[0].legend()
    fig.suptitle(f"Allocation energy per environment, {result['robots']} robots (mean of runs)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def build_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--envs", type=int, default=5, help="environments (layout seeds 0..envs-1)")
    parser.add_argument("--runs", type=int, default=5, help="runs per environment (states of charge, random draws)")
    parser.add_argument("--robots", type=int, default=3, help="robots per mission")
    parser.add_argument(
        "--methods",
        nargs="+",
        choices=METHODS,
        default=list(METHODS),
        help="allocators to fly (random and gnn are needed for the table)",
    )
    parser.add_argument("--battery-model", choices=("dfn", "spme", "spm"), default="dfn", help="the agents' batteries")
    add_docs_argument(parser, "gaem")
    parser.add_argument(
        "--plot",
        type=Path,
        default=None,
        help=f"bar plot (PNG); default: gaem.png beside the --write-docs file ({DEFAULT.parent / 'gaem.png'}), "
        "none without it",
    )
    parser.add_argument("--json", type=Path, default=None, help="write every run as JSON here")
    parser.add_argument(
        "--from-json",
        type=Path,
        default=None,
        help="redraw the table and plot from a --json file of an earlier run, flying nothing",
    )


def main(args: argparse.Namespace) -> int:
    if not {"random", "gnn"} <= set(args.methods):
        raise SystemExit("--methods must include random and gnn: the table compares them")
    result = json.loads(args.from_json.read_text()) if args.from_json else run(args)
    plot = figure_path(args.plot, args.out, "gaem.png")
    if plot:
        bar_plot(result, plot)
    report = markdown(result, plot)
    print(report)
    if args.out:
        write_section("gaem", report, args.out)
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return 0
