"""Step cost of the battery models: what one control tick pays for its PyBaMM battery.

Each model is stepped as an agent steps it (`Battery.draw` at the nominal power, one 0.1 s tick a
step) on fresh packs; repeats are interleaved across models so that load from other processes on
a shared machine falls on all of them alike. Reported per model, for wall time and for the CPU
time of the stepping thread: the median over repeats of each repeat's p50 and p95, with the
spread (min to max) over repeats.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from agents.battery import Battery
from agents.power import nominal_power
from base.platform import DT
from base.runtime import machine
from benchmarks.report import add_docs_argument, spread, write_section
from benchmarks.system import fleet


def _loadavg() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


#: (label, model, mesh points): PyBaMM's default mesh for each model, and the DFN's coarser option.
CASES = (("DFN", "dfn", None), ("SPMe", "spme", None), ("SPM", "spm", None), ("DFN, 10-point mesh", "dfn", 10))


def step_times_ms(model: str, steps: int, mesh_points: int | None = None) -> dict[str, np.ndarray]:
    """Wall and CPU time of `steps` nominal-power ticks on a fresh pack, after the set-up step.

    The CPU time of this thread is what the step itself costs; wall time adds the waits for a
    core that other processes hold, which is what an agent on a loaded machine sees.
    """
    battery = Battery(model, mesh_points=mesh_points)
    battery.draw(nominal_power(), DT)
    wall, cpu = np.empty(steps), np.empty(steps)
    for k in range(steps):
        w0, c0 = time.perf_counter(), time.thread_time()
        battery.draw(nominal_power(), DT)
        wall[k], cpu[k] = time.perf_counter() - w0, time.thread_time() - c0
    return {"wall": wall * 1e3, "cpu": cpu * 1e3}


def _cell(stats: dict[str, float], key: str) -> str:
    return f"{stats[key]:.2f} [{stats[key + '_min']:.2f}, {stats[key + '_max']:.2f}]"


def run(
    out_md: Path | None, steps: int = 400, repeats: int = 3, command: str | None = None, fleet_runs: int = 3
) -> dict:
    """Measure every case and the fleet's lockstep speed; print the markdown, and write it as the
    'battery' section of `out_md` if given."""
    if command is None:
        command = " ".join(["dream", *sys.argv[1:]])
    load_start = _loadavg()
    per_case: dict[str, list[dict[str, float]]] = {label: [] for label, _, _ in CASES}
    for _ in range(repeats):
        for label, model, mesh_points in CASES:
            t = step_times_ms(model, steps, mesh_points)
            per_case[label].append(
                {f"{clock}_p{q}": float(np.percentile(t[clock], q)) for clock in ("wall", "cpu") for q in (50, 95)}
            )
    results: dict[str, dict[str, float]] = {}
    for label, runs in per_case.items():
        results[label] = {}
        for key in runs[0]:
            values = np.array([r[key] for r in runs])
            results[label].update(
                {key: float(np.median(values)), f"{key}_min": float(values.min()), f"{key}_max": float(values.max())}
            )
    lines = [
        f"`{command}`",
        "",
        f"Machine: {machine()}; load average {load_start} at start, {_loadavg()} at end.",
        f"{steps} steps of {DT} s at the nominal {nominal_power():.0f} W per repeat, {repeats} repeats; "
        "milliseconds per step, median over repeats [min, max].",
        "",
        "| model | wall p50 | wall p95 | CPU p50 | CPU p95 |",
        "|---|---|---|---|---|",
    ]
    for label, r in results.items():
        cells = " | ".join(_cell(r, key) for key in ("wall_p50", "wall_p95", "cpu_p50", "cpu_p95"))
        lines.append(f"| {label} | {cells} |")
    speeds = fleet_speeds(runs=fleet_runs) if fleet_runs else {}
    if speeds:
        lines += [
            "",
            "Lockstep speed of whole missions with each battery model (sim s per wall s, "
            f"median [min-max] over seeds 0-{fleet_runs - 1}):",
            "",
            "| model | 3 robots | 8 robots |",
            "|---|---|---|",
        ]
        lines += [f"| {m} | {spread(v[3])} | {spread(v[8])} |" for m, v in speeds.items()]
    table = "## Battery models\n\n" + "\n".join(lines) + "\n"
    print(table)
    if out_md:
        write_section("battery", table, out_md)
    return {"command": command, "steps": steps, "repeats": repeats, "cases": results, "lockstep": speeds}


def fleet_speeds(runs: int) -> dict[str, dict[int, list[float]]]:
    """Sim seconds per wall second of real missions (world, agents, logger) with each model."""
    tmp = Path(tempfile.mkdtemp(prefix="dream-battery-"))
    out: dict[str, dict[int, list[float]]] = {}
    for model in ("dfn", "spme", "spm"):
        out[model] = {}
        for robots in (3, 8):
            summaries = [
                fleet(tmp, "--robots", str(robots), "--seed", str(seed), "--battery-model", model)
                for seed in range(runs)
            ]
            out[model][robots] = [s["sim_time_s"] / s["world"]["wall_s"] for s in summaries]
    return out


def build_parser(parser: argparse.ArgumentParser) -> None:
    add_docs_argument(parser, "battery")
    parser.add_argument("--fleet-runs", type=int, default=3, help="missions per model and fleet size (0: none)")
    parser.add_argument("--steps", type=int, default=400, help="steps per model and repeat (>= 300)")
    parser.add_argument("--repeats", type=int, default=3, help="fresh packs per model")


def main(args: argparse.Namespace) -> int:
    run(args.out, steps=args.steps, repeats=args.repeats, fleet_runs=args.fleet_runs)
    return 0
