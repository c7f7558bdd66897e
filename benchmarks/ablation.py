"""`dream bench ablation`: does RTD3's categorized buffer learn faster? Same budget, same seeds.

Three variants, each trained with `dream train policy` (the real entry point, one torch thread per
run) for the same number of environment steps and from the same seeds:

- `rtd3-categorized`: RTD3 networks, the Reward Categorized Replay Buffer, the curriculum;
- `rtd3-uniform`: the same with a plain uniform buffer;
- `td3-800-600`: the plain TD3 800/600 networks, uniform buffer, no curriculum (top level only).

Everything else is the recipe of the shipped weights (docs/policy.md): reactive warm-up, progress
shaping, batch 64, tau 0.01. The learning curve of a run is its validation success at the top
level (30 fixed layouts no training sees) every `--eval-every` steps. Reported: one plot of every
curve, and per variant the steps at which each seed first reached 80 % and 95 % validation success.
"""

from __future__ import annotations

import argparse
import csv
import shlex
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from base.runtime import machine
from benchmarks.report import DEFAULT, add_docs_argument, figure_path, write_section

RECIPE = [
    "--batch-size",
    "64",
    "--utd",
    "1",
    "--tau",
    "0.01",
    "--shaping",
    "10",
    "--warmup",
    "reactive",
    "--warmup-steps",
    "6000",
    "--learning-starts",
    "1000",
    "--promote",
    "0.8",
    "--expl-noise",
    "0.15",
]
VARIANTS = {
    "rtd3-categorized": ["--arch", "rtd3", "--buffer", "categorized"],
    "rtd3-uniform": ["--arch", "rtd3", "--buffer", "uniform"],
    "td3-800-600": ["--arch", "td3", "--buffer", "uniform", "--no-curriculum"],
}


def train(variant: str, seed: int, steps: int, eval_every: int, root: Path) -> tuple[str, int, list[dict], float]:
    out = root / f"{variant}-seed{seed}"
    cmd = [
        sys.executable,
        "-m",
        "dream.cli",
        "train",
        "policy",
        "--steps",
        str(steps),
        "--seed",
        str(seed),
        "--out",
        str(out),
        "--eval-every",
        str(eval_every),
        *RECIPE,
        *VARIANTS[variant],
    ]
    t0 = time.monotonic()
    with (root / f"{variant}-seed{seed}.log").open("w") as log:
        code = subprocess.run(cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT).returncode
    if code != 0:
        raise RuntimeError(f"{shlex.join(cmd)} exited {code}: see {log.name}")
    with (out / "curve.csv").open() as f:
        return variant, seed, list(csv.DictReader(f)), time.monotonic() - t0


def first_reaching(rows: list[dict], level: float) -> int | None:
    return next((int(r["env_steps"]) for r in rows if float(r["val_success_rate"]) >= level), None)


def plot(curves: dict[tuple[str, int], list[dict]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    colours = dict(zip(VARIANTS, ("tab:blue", "tab:orange", "tab:grey")))
    for (variant, seed), rows in sorted(curves.items()):
        steps = [int(r["env_steps"]) for r in rows]
        ax.plot(
            steps,
            [float(r["val_success_rate"]) for r in rows],
            color=colours[variant],
            alpha=0.8,
            label=variant if seed == min(s for v, s in curves if v == variant) else None,
        )
    for level in (0.8, 0.95):
        ax.axhline(level, color="k", lw=0.5, ls=":")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("validation success (top level, 30 layouts)")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)


def build_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--steps", type=int, default=50_000, help="environment steps of every run")
    parser.add_argument("--seeds", default="0,1,2", help="training seeds, comma-separated")
    parser.add_argument("--eval-every", type=int, default=5_000, help="steps between validations of every run")
    parser.add_argument("--jobs", type=int, default=2, help="runs side by side (one core each)")
    parser.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated, of " + ", ".join(VARIANTS))
    parser.add_argument(
        "--runs-dir", type=Path, default=Path("runs/ablation"), help="where every run writes its checkpoints and log"
    )
    parser.add_argument(
        "--plot",
        type=Path,
        default=None,
        help=f"learning curves (PNG); default: ablation.png beside the --write-docs file "
        f"({DEFAULT.parent / 'ablation.png'}), none without it",
    )
    add_docs_argument(parser, "ablation")


def main(args: argparse.Namespace) -> int:
    command = "dream bench ablation " + shlex.join(sys.argv[3:])
    seeds = [int(s) for s in args.seeds.split(",")]
    variants = args.variants.split(",")
    args.runs_dir.mkdir(parents=True, exist_ok=True)
    jobs = [(v, s) for s in seeds for v in variants]
    curves: dict[tuple[str, int], list[dict]] = {}
    wall: dict[tuple[str, int], float] = {}
    with ThreadPoolExecutor(args.jobs) as pool:
        futures = [pool.submit(train, v, s, args.steps, args.eval_every, args.runs_dir) for v, s in jobs]
        for done in futures:
            variant, seed, rows, seconds = done.result()
            curves[variant, seed], wall[variant, seed] = rows, seconds
            print(
                f"{variant} seed {seed}: final validation {rows[-1]['val_success_rate']} in {seconds:.0f} s",
                file=sys.stderr,
            )
    figure = figure_path(args.plot, args.out, "ablation.png")
    if figure:
        plot(curves, figure)

    def cell(variant: str, level: float) -> str:
        reached = [first_reaching(curves[variant, s], level) for s in seeds]
        text = ", ".join("-" if r is None else f"{r // 1000}k" for r in reached)
        return f"{text} ({sum(r is not None for r in reached)}/{len(seeds)})"

    table = [
        "| variant | steps to 80 % (per seed) | steps to 95 % (per seed) | best validation success "
        "(median [min-max]) | final | wall min per run |",
        "|---|---|---|---|---|---|",
    ]
    for v in variants:
        best = [max(float(r["val_success_rate"]) for r in curves[v, s]) for s in seeds]
        final = [float(curves[v, s][-1]["val_success_rate"]) for s in seeds]
        table.append(
            f"| {v} | {cell(v, 0.8)} | {cell(v, 0.95)} | {np.median(best):.2f} [{min(best):.2f}-{max(best):.2f}] "
            f"| {np.median(final):.2f} | {np.median([wall[v, s] for s in seeds]) / 60:.0f} |"
        )
    report = "\n".join(
        [
            "## RTD3 ablation: categorized vs uniform buffer vs plain TD3 800/600",
            "",
            f"Command: `{command}`  ",
            f"Machine: {machine()}, {args.jobs} runs side by side, one torch thread each  ",
            f"{args.steps} environment steps per run, seeds {args.seeds}; recipe `{' '.join(RECIPE)}` plus per variant: "
            + "; ".join(f"{v}: `{' '.join(VARIANTS[v])}`" for v in variants)
            + ".",
            "",
            *table,
            "",
            (f"Learning curves: `{figure}`. " if figure else "") + "'-': not reached within the budget.",
        ]
    )
    print(report)
    if args.out:
        write_section("ablation", report, args.out)
    return 0
