"""`dream eval allocator`: every allocator on the same random instances, against the optimum.

Instances have random poses, goals and states of charge and docks placed apart from the starts
(`--docks start` puts them at the start poses). Per method: the mean planned energy of a plan, the
number of instances where it strands a robot, and the mean wall time of one decision. The paper's
GAEM is `reduction_vs_random` = (E_random - E) / E_random from the mean energies; `gap_vs_optimal`
= (E - E_optimal) / E_optimal.

`--radio-range R`: each robot hears only the robots within R of its start (one hop, nothing relayed,
as `dream run --radio-range`). Every method but `optimal` then decides on local information: each
robot plans its neighbourhood (itself and the robots it hears) for every goal and takes its own part
of that plan. The parts need not fit together: `conflicts_end` counts goals held by more than one
robot, `goals_uncovered` the goals nobody holds; energies and stranding are those of the robots'
own parts. `optimal` stays the full-information bound, computed centrally. The `auction` is the exception
that bids over the radio: its claims spread hop by hop, as in CBAA (`allocator.auction.run_auction_over`;
`rounds`: the mean rounds to settle, each one message a robot). `connected_share`: the share of
instances whose radio graph joins all robots (hop by hop).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path
from typing import NotRequired, TypedDict

import numpy as np
from tqdm import tqdm

from allocator.auction import AuctionAllocator
from allocator.baselines import Allocator
from allocator.energy import MODELS, EnergyModel, energy_model
from allocator.methods import METHODS, make_allocator
from allocator.problem import DOCK_MODES, Costs, Instance, Plan, random_instance
from protocol.radio import connected, links_within, neighbours


class MethodResult(TypedDict):
    """One method's entry of `evaluate`: energies in the model's `unit`."""

    mean_energy: float
    unit: str
    stranded: int
    mean_decision_ms: float
    reduction_vs_random: float
    gap_vs_optimal: float
    #: with a finite radio only (`--radio-range`): see the module's docstring
    conflicts_end: NotRequired[int]
    goals_uncovered: NotRequired[int]
    connected_share: NotRequired[float]
    rounds: NotRequired[float]


def local_plan(allocator: Allocator, instance: Instance, model: EnergyModel, pairs: tuple[int, ...]) -> Plan:
    """What each robot decides on what reaches it: its own part of `allocator`'s plan for itself and
    the robots it hears (`pairs`: the radio's links), for every goal. Not checked: parts may clash."""
    goals: list[int | None] = []
    docks: list[int] = []
    for i in range(instance.n_robots):
        members = sorted(neighbours(pairs, i) | {i})
        near = Instance(instance.robots[members], instance.goals, instance.docks, instance.arena, instance.margin_wh)
        plan = allocator.allocate(near, model)
        goals.append(plan.goals[members.index(i)])
        docks.append(plan.docks[members.index(i)])
    return Plan(tuple(goals), tuple(docks))


def evaluate(
    robots: int,
    goals: int,
    instances: int,
    seed: int,
    model_name: str,
    docks: str,
    weights: Path | None,
    progress: bool,
    radio_range: float = 0.0,
) -> dict[str, MethodResult]:
    """One entry per method: mean_energy, stranded, mean_decision_ms, reduction_vs_random, gap_vs_optimal
    (and with `radio_range` > 0 conflicts_end, goals_uncovered, connected_share)."""
    model = energy_model(model_name)
    allocators = {name: make_allocator(name, seed, weights) for name in METHODS}
    rng = np.random.default_rng(seed)
    energy: dict[str, list[float]] = {name: [] for name in METHODS}
    stranded = dict.fromkeys(METHODS, 0)
    conflicts = dict.fromkeys(METHODS, 0)
    uncovered = dict.fromkeys(METHODS, 0)
    joined = 0
    rounds: list[int] = []
    seconds: dict[str, list[float]] = {name: [] for name in METHODS}
    for _ in tqdm(range(instances), desc=f"{robots} robots", disable=not progress, file=sys.stderr):
        inst = random_instance(rng, robots, goals, docks=docks)
        costs = Costs.of(inst, model)
        pairs = (
            links_within(inst.robots[:, 0].tolist(), inst.robots[:, 1].tolist(), radio_range)
            if radio_range > 0
            else None
        )
        joined += pairs is None or connected(pairs, robots)
        for name, allocator in allocators.items():
            t = time.perf_counter()
            if pairs is not None and isinstance(allocator, AuctionAllocator):
                plan, n_rounds = allocator.allocate_over(inst, model, pairs)
                rounds.append(n_rounds)
            elif pairs is not None and name != "optimal":
                plan = local_plan(allocator, inst, model, pairs)
            else:
                plan = allocator.allocate(inst, model)
                plan.check(inst)
            seconds[name].append(time.perf_counter() - t)
            held = [g for g in plan.goals if g is not None]
            conflicts[name] += len(held) - len(set(held))
            uncovered[name] += inst.n_goals - len(set(held))
            energy[name].append(costs.energy(plan))
            stranded[name] += bool(costs.stranded(plan).any())
    e_random, e_opt = np.mean(energy["random"]), np.mean(energy["optimal"])
    results: dict[str, MethodResult] = {}
    for name in METHODS:
        results[name] = {
            "mean_energy": float(np.mean(energy[name])),
            "unit": model.unit,
            "stranded": stranded[name],
            "mean_decision_ms": 1e3 * float(np.mean(seconds[name])),
            "reduction_vs_random": float((e_random - np.mean(energy[name])) / e_random),
            "gap_vs_optimal": float((np.mean(energy[name]) - e_opt) / e_opt),
        }
        if radio_range > 0:
            results[name]["conflicts_end"] = conflicts[name]
            results[name]["goals_uncovered"] = uncovered[name]
            results[name]["connected_share"] = joined / instances
    if radio_range > 0:
        results["auction"]["rounds"] = float(np.mean(rounds))
    return results


def ranking(results: dict[str, MethodResult]) -> list[str]:
    """The methods as the optimum ranks plans: fewer goals left uncovered (with a radio), then fewer
    instances with a robot stranded, then less energy. A method that strands more is worse, however
    little it spends."""
    return sorted(
        results,
        key=lambda m: (results[m].get("goals_uncovered", 0), results[m]["stranded"], results[m]["mean_energy"]),
    )


def table(results: dict[str, MethodResult], instances: int) -> str:
    radio = "conflicts_end" in results["optimal"]
    extra = " goals held twice | goals uncovered |" if radio else ""
    rows = [
        f"| method | mean energy ({results['random']['unit']}) | stranded / {instances} | decision ms "
        f"| reduction vs random | gap to optimum |{extra}",
        "|---" * (8 if radio else 6) + "|",
    ]
    for name, r in results.items():
        rows.append(
            f"| {name} | {r['mean_energy']:.4f} | {r['stranded']} | {r['mean_decision_ms']:.2f} | "
            f"{100 * r['reduction_vs_random']:.1f} % | {100 * r['gap_vs_optimal']:.2f} % |"
            + (f" {r['conflicts_end']} | {r['goals_uncovered']} |" if radio else "")
        )
    share = results["gnn"]["reduction_vs_random"] / results["optimal"]["reduction_vs_random"]
    rows.append(f"\nGNN reduction vs random is {100 * share:.1f} % of the optimum's.")
    rows.append(
        "Ranked (fewer goals uncovered, then fewer stranded, then less energy): " + " > ".join(ranking(results)) + "."
    )
    if radio:
        rows.append(
            "Every method but `optimal` (the full-information bound) and `auction` (claims passed on hop by hop, "
            f"{results['auction']['rounds']:.1f} rounds on average) decided on each robot's local information; "
            f"the radio graph joined all robots in {100 * results['optimal']['connected_share']:.0f} % of the instances. "
            "A plan that leaves goals uncovered spends less: compare energies only at equal coverage."
        )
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
    parser.add_argument(
        "--radio-range",
        type=float,
        default=0.0,
        help="each robot hears only robots within this many metres of it, and decides on what it hears "
        "(0: every robot hears every robot)",
    )
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    import torch  # here: the GNN's; `--help` and a bad option answer before it loads

    torch.set_num_threads(1)
    goals = args.robots if args.goals is None else args.goals
    results = evaluate(
        args.robots,
        goals,
        args.instances,
        args.seed,
        args.energy_model,
        args.docks,
        args.weights,
        not args.quiet,
        args.radio_range,
    )
    print(
        f"`dream eval allocator {shlex.join(sys.argv[3:])}`: {args.robots} robots, {goals} goals, "
        f"{args.instances} instances, docks {args.docks}, {args.energy_model} energy model"
        + (f", radio range {args.radio_range:g} m" if args.radio_range else "")
        + "\n"
    )
    print(table(results, args.instances))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0
