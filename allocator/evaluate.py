"""`dream eval allocator`: every allocator on the same random instances, against the optimum.

Instances have random poses, goals and states of charge and docks placed apart from the starts
(`--docks start` puts them at the start poses). Per method: the mean planned energy of a plan, the
number of instances where it strands a robot, and the mean wall time of one decision. The paper's
GAEM is `reduction_vs_random` = (E_random - E) / E_random from the mean energies; `gap_vs_optimal`
= (E - E_optimal) / E_optimal.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path
from typing import TypedDict

import numpy as np
from tqdm import tqdm

from allocator.energy import MODELS, energy_model
from allocator.methods import METHODS, make_allocator
from allocator.problem import DOCK_MODES, Costs, random_instance


class MethodResult(TypedDict):
    """One method's entry of `evaluate`: energies in the model's `unit`."""

    mean_energy: float
    unit: str
    stranded: int
    mean_decision_ms: float
    reduction_vs_random: float
    gap_vs_optimal: float


def evaluate(
    robots: int,
    goals: int,
    instances: int,
    seed: int,
    model_name: str,
    docks: str,
    weights: Path | None,
    progress: bool,
) -> dict[str, MethodResult]:
    """One entry per method: mean_energy, stranded, mean_decision_ms, reduction_vs_random, gap_vs_optimal."""
    model = energy_model(model_name)
    allocators = {name: make_allocator(name, seed, weights) for name in METHODS}
    rng = np.random.default_rng(seed)
    energy: dict[str, list[float]] = {name: [] for name in METHODS}
    stranded = dict.fromkeys(METHODS, 0)
    seconds: dict[str, list[float]] = {name: [] for name in METHODS}
    for _ in tqdm(range(instances), desc=f"{robots} robots", disable=not progress, file=sys.stderr):
        inst = random_instance(rng, robots, goals, docks=docks)
        costs = Costs.of(inst, model)
        for name, allocator in allocators.items():
            t = time.perf_counter()
            plan = allocator.allocate(inst, model)
            seconds[name].append(time.perf_counter() - t)
            plan.check(inst)
            energy[name].append(costs.energy(plan))
            stranded[name] += bool(costs.stranded(plan).any())
    e_random, e_opt = np.mean(energy["random"]), np.mean(energy["optimal"])
    return {
        name: {
            "mean_energy": float(np.mean(energy[name])),
            "unit": model.unit,
            "stranded": stranded[name],
            "mean_decision_ms": 1e3 * float(np.mean(seconds[name])),
            "reduction_vs_random": float((e_random - np.mean(energy[name])) / e_random),
            "gap_vs_optimal": float((np.mean(energy[name]) - e_opt) / e_opt),
        }
        for name in METHODS
    }


def table(results: dict[str, MethodResult], instances: int) -> str:
    rows = [
        f"| method | mean energy ({results['random']['unit']}) | stranded / {instances} | decision ms "
        "| reduction vs random | gap to optimum |",
        "|---|---|---|---|---|---|",
    ]
    for name, r in results.items():
        rows.append(
            f"| {name} | {r['mean_energy']:.4f} | {r['stranded']} | {r['mean_decision_ms']:.2f} | "
            f"{100 * r['reduction_vs_random']:.1f} % | {100 * r['gap_vs_optimal']:.2f} % |"
        )
    share = results["gnn"]["reduction_vs_random"] / results["optimal"]["reduction_vs_random"]
    rows.append(f"\nGNN reduction vs random is {100 * share:.1f} % of the optimum's.")
    return "\n".join(rows)


def build_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robots", type=int, default=3, help="robots in every instance")
    parser.add_argument("--goals", type=int, default=None, help="goals (default: one per robot)")
    parser.add_argument("--instances", type=int, default=100, help="random instances every allocator plans")
    parser.add_argument("--seed", type=int, default=0, help="seeds the instances and the random allocator")
    parser.add_argument(
        "--energy-model",
        choices=MODELS,
        default="fitted",
        help="what a plan's energy is priced with: the model fitted to the batteries, or the paper's",
    )
    parser.add_argument("--docks", choices=DOCK_MODES, default="apart", help="docks placed apart or at the starts")
    parser.add_argument("--weights", type=Path, default=None, help="GNN weights (default: the shipped ones)")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    import torch  # here: the GNN's; `--help` and a bad option answer before it loads

    torch.set_num_threads(1)
    goals = args.robots if args.goals is None else args.goals
    results = evaluate(
        args.robots, goals, args.instances, args.seed, args.energy_model, args.docks, args.weights, not args.quiet
    )
    print(
        f"`dream eval allocator {shlex.join(sys.argv[3:])}`: {args.robots} robots, {goals} goals, "
        f"{args.instances} instances, docks {args.docks}, {args.energy_model} energy model\n"
    )
    print(table(results, args.instances))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0
