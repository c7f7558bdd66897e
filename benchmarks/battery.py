"""Step cost of the battery models: what one control tick pays for its PyBaMM battery.

Each model is stepped as an agent steps it (`Battery.draw` at the nominal power, one 0.1 s tick a
step) on fresh packs; repeats are interleaved across models so that load from other processes on
a shared machine falls on all of them alike. Reported per model: the median over repeats of each
repeat's p50 and p95, with the spread (min to max) over repeats.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np

from agents.battery import Battery
from agents.power import nominal_power
from world.robot import DT


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _loadavg() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


#: (label, model, mesh points): PyBaMM's default mesh for each model, and the DFN's coarser option.
CASES = (("DFN", "dfn", None), ("SPMe", "spme", None), ("SPM", "spm", None), ("DFN, 10-point mesh", "dfn", 10))


def step_times_ms(model: str, steps: int, mesh_points: int | None = None) -> np.ndarray:
    """Wall time of `steps` nominal-power ticks on a fresh pack, after the solver's set-up step."""
    battery = Battery(model, mesh_points=mesh_points)
    battery.draw(nominal_power(), DT)
    times = np.empty(steps)
    for k in range(steps):
        start = time.perf_counter()
        battery.draw(nominal_power(), DT)
        times[k] = time.perf_counter() - start
    return times * 1e3


def run(out_md: str | None, steps: int = 400, repeats: int = 3, command: str | None = None) -> dict:
    """Measure every model, print the markdown table and write it to `out_md` if given."""
    if command is None:
        prog = "dream" if sys.argv[0].endswith("dream") else "python -m benchmarks.battery"
        command = " ".join([prog, *sys.argv[1:]])
    load_start = _loadavg()
    per_case: dict[str, list[tuple[float, float]]] = {label: [] for label, _, _ in CASES}
    for _ in range(repeats):
        for label, model, mesh_points in CASES:
            t = step_times_ms(model, steps, mesh_points)
            per_case[label].append((float(np.percentile(t, 50)), float(np.percentile(t, 95))))
    results = {}
    for label, runs in per_case.items():
        p50, p95 = np.array(runs).T
        results[label] = {
            "p50_ms": float(np.median(p50)), "p50_min": float(p50.min()), "p50_max": float(p50.max()),
            "p95_ms": float(np.median(p95)), "p95_min": float(p95.min()), "p95_max": float(p95.max()),
        }
    lines = [
        f"`{command}`",
        "",
        f"Machine: {os.cpu_count()} CPUs ({len(os.sched_getaffinity(0))} usable), {_cpu_model()}; "
        f"load average {load_start} at start, {_loadavg()} at end (the machine is shared).",
        f"{steps} steps of {DT} s at the nominal {nominal_power():.0f} W per repeat, {repeats} repeats; "
        "median over repeats [min, max].",
        "",
        "| model | step p50 (ms) | step p95 (ms) |",
        "|---|---|---|",
    ]
    for label, r in results.items():
        lines.append(f"| {label} | {r['p50_ms']:.2f} [{r['p50_min']:.2f}, {r['p50_max']:.2f}] "
                     f"| {r['p95_ms']:.2f} [{r['p95_min']:.2f}, {r['p95_max']:.2f}] |")
    table = "\n".join(lines) + "\n"
    print(table)
    if out_md:
        with open(out_md, "w") as f:
            f.write(table)
    return {"command": command, "steps": steps, "repeats": repeats, "cases": results}


def build_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", metavar="PATH.md", help="also write the markdown table here")
    parser.add_argument("--steps", type=int, default=400, help="steps per model and repeat (>= 300)")
    parser.add_argument("--repeats", type=int, default=3, help="fresh packs per model")


def main(args: argparse.Namespace) -> int:
    run(args.out, steps=args.steps, repeats=args.repeats)
    return 0


if __name__ == "__main__":
    _parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    build_parser(_parser)
    sys.exit(main(_parser.parse_args()))
