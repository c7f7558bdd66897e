"""`dream train allocator`: train the GNN allocator on small random teams.

Instances: 2-5 robots, as many goals or up to two more, docks at the start poses or apart, random
states of charge, and a mix of energy models (the fitted one, the paper's, and random linear ones
with any ratio of turning to driving cost) so that the network does not hang on one model's numbers.
Each is labelled with its exact optimum.

Loss, following the paper: the expected total energy of the journeys under the soft assignment
(Sinkhorn-normalised robot-goal scores, then dock scores), divided by the optimum's energy (a
per-instance scale, so that large and small instances weigh alike), plus a heavy penalty on the
expected stranding. `--supervised W` adds W times the cross-entropy of the scores toward the
optimum's goal and dock; it is off by default because it did not help (see docs/allocator.md).
Adam, lr 0.005. The checkpoint with the least validation gap to the optimum is kept.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from tqdm import tqdm

from allocator.baselines import OptimalAllocator
from allocator.energy import MODELS, EnergyModel, energy_model
from allocator.problem import DOCK_MODES, Costs, random_instance

if TYPE_CHECKING:  # at run time torch and the GNN load where they are used: `--help` answers before
    import torch

    from allocator.gnn import AllocatorGNN, Encoded

SINKHORN_ITERS = 20


@dataclass(frozen=True)
class Sample:
    """An encoded instance with its optimum: goal and dock per robot, and its energy (normalised)."""

    encoded: Encoded
    goal: np.ndarray
    dock: np.ndarray
    energy: float


def random_model(rng: np.random.Generator, like: EnergyModel) -> EnergyModel:
    """A linear model in Wh around `like`'s driving cost, turning worth 0.05 to 20 m of driving per radian."""
    per_m = like.per_m * rng.uniform(0.5, 2.0)
    return EnergyModel("random", per_m, per_m * float(np.exp(rng.uniform(np.log(0.05), np.log(20.0)))))


def pick_model(rng: np.random.Generator, kinds: list[str], base: dict[str, EnergyModel]) -> EnergyModel:
    kind = kinds[rng.integers(len(kinds))]
    return random_model(rng, base["fitted"]) if kind == "random" else base[kind]


def make_samples(
    rng: np.random.Generator, robots: int, goals: int, count: int, kinds: list[str], base: dict[str, EnergyModel]
) -> list[Sample]:
    from allocator.gnn import encode

    out = []
    optimal = OptimalAllocator()
    for _ in range(count):
        inst = random_instance(rng, robots, goals, docks=DOCK_MODES[rng.integers(len(DOCK_MODES))])
        model = pick_model(rng, kinds, base)
        costs = Costs.of(inst, model)
        plan = optimal.allocate(inst, model)
        enc = encode(inst, model, costs)
        goal = [g for g in plan.goals if g is not None]
        assert len(goal) == robots  # goals >= robots: every robot has one
        energy = float(enc.journey[np.arange(robots), goal, list(plan.docks)].sum())
        out.append(Sample(enc, np.array(plan.goals), np.array(plan.docks), energy))
    return out


def sinkhorn(scores: torch.Tensor, iters: int = SINKHORN_ITERS) -> torch.Tensor:
    """Soft assignment of rows (B, R, C) with R <= C: rows sum to 1, columns to about at most 1 (dummy
    rows pad). It ends on the rows, so that no robot can shed part of its journey onto a dummy."""
    import torch

    b, r, c = scores.shape
    log = torch.cat([scores, scores.new_zeros(b, c - r, c)], dim=1)
    for _ in range(iters):
        log = log - torch.logsumexp(log, dim=1, keepdim=True)
        log = log - torch.logsumexp(log, dim=2, keepdim=True)
    return log[:, :r].exp()


def loss_terms(net: AllocatorGNN, samples: list[Sample]) -> dict[str, torch.Tensor]:
    """Expected energy over the optimum's, expected stranding, and cross-entropy to the optimum."""
    import torch
    import torch.nn.functional as F

    from allocator.gnn import batch

    graph = batch([s.encoded for s in samples])
    s_rg, s_gd = net(graph)
    b, n, m, d = graph.sizes
    journey = torch.as_tensor(np.stack([s.encoded.journey for s in samples]), dtype=torch.float32)
    budget = torch.as_tensor(np.stack([s.encoded.budget for s in samples]), dtype=torch.float32)
    optimum = torch.as_tensor([s.energy for s in samples], dtype=torch.float32)
    goal = torch.as_tensor(np.stack([s.goal for s in samples]))
    dock = torch.as_tensor(np.stack([s.dock for s in samples]))
    p = sinkhorn(s_rg)
    q = sinkhorn((p[..., None] * s_gd).sum(dim=2))
    over = journey - budget[:, :, None, None]
    strand = (over > 0).float() * (1.0 + over.clamp(min=0))
    energy = torch.einsum("bij,bik,bijk->b", p, q, journey) / optimum
    stranding = torch.einsum("bij,bik,bijk->b", p, q, strand)
    chosen_gd = s_gd[torch.arange(b)[:, None], torch.arange(n)[None], goal]  # (B, N, D)
    ce = F.cross_entropy(s_rg.reshape(b * n, m), goal.reshape(-1)) + F.cross_entropy(
        chosen_gd.reshape(b * n, d), dock.reshape(-1)
    )
    return {"energy": energy.mean(), "stranding": stranding.mean(), "ce": ce}


def validation_gap(net: AllocatorGNN, sets: list[tuple[list, EnergyModel]]) -> float:
    """Gap of the decoded (and repaired) GNN plans to the optimum, from the summed energies."""
    from allocator.gnn import GNNAllocator

    allocator = GNNAllocator(net=net)
    e_gnn = e_opt = 0.0
    for instances, model in sets:
        for inst, opt_energy in instances:
            e_gnn += Costs.of(inst, model).energy(allocator.allocate(inst, model))
            e_opt += opt_energy
    net.train()
    return e_gnn / e_opt - 1.0


def build_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, default=0, help="seeds the instances, the batches and the weights")
    parser.add_argument("--steps", type=int, default=3000, help="optimiser steps")
    parser.add_argument("--batch-size", type=int, default=32, help="instances per optimiser step")
    parser.add_argument("--lr", type=float, default=0.005, help="Adam learning rate (the paper's)")
    parser.add_argument("--robots", default="2,3,4,5", help="team sizes to train on")
    parser.add_argument("--extra-goals", default="0,1,2", help="goals beyond one per robot")
    parser.add_argument("--instances", type=int, default=300, help="training instances per (robots, goals) size")
    parser.add_argument(
        "--models",
        default="fitted,paper,random",
        help=f"energy models to draw instances from: {', '.join(MODELS)}, random",
    )
    parser.add_argument("--strand-penalty", type=float, default=10.0, help="weight of the expected stranding")
    parser.add_argument("--supervised", type=float, default=0.0, help="weight of the cross-entropy to the optimum")
    parser.add_argument("--val-every", type=int, default=250, help="steps between validations")
    parser.add_argument(
        "--val-instances",
        type=int,
        default=40,
        help="validation instances per team size (3 and 5 robots) and model (fitted, paper)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="weights to write, and their .json beside (default: the shipped ones, allocator/weights/gnn.pt)",
    )
    parser.add_argument(
        "--plot", type=Path, default=None, help="loss curve PNG (default: allocator/weights/gnn_loss.png)"
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def main(args: argparse.Namespace) -> int:
    import torch  # here: `--help` and a bad option answer before it loads

    from allocator.gnn import WEIGHTS, AllocatorGNN

    command = "dream train allocator " + shlex.join(sys.argv[3:])
    args.out = args.out or WEIGHTS
    args.plot = args.plot or WEIGHTS.with_name("gnn_loss.png")
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    kinds = args.models.split(",")
    base = {name: energy_model(name) for name in MODELS}
    sizes = [(n, n + e) for n in map(int, args.robots.split(",")) for e in map(int, args.extra_goals.split(","))]
    t0 = time.perf_counter()
    buckets = [
        make_samples(rng, n, m, args.instances, kinds, base)
        for n, m in tqdm(sizes, desc="label", disable=args.quiet, file=sys.stderr)
    ]
    val_rng = np.random.default_rng(args.seed + 1)
    val_sets = []
    optimal = OptimalAllocator()
    for name in ("fitted", "paper"):
        model = base[name]
        insts = [random_instance(val_rng, n, n) for n in (3, 5) for _ in range(args.val_instances)]
        val_sets.append(([(i, Costs.of(i, model).energy(optimal.allocate(i, model))) for i in insts], model))
    label_s = time.perf_counter() - t0

    net = AllocatorGNN()
    optimiser = torch.optim.Adam(net.parameters(), lr=args.lr)
    history: dict[str, list[float]] = {"step": [], "loss": [], "energy": [], "stranding": [], "ce": []}
    val: dict[str, list[float]] = {"step": [], "gap": []}
    best = float("inf")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    bar = tqdm(range(1, args.steps + 1), desc="train", disable=args.quiet, file=sys.stderr)
    for step in bar:
        bucket = buckets[rng.integers(len(buckets))]
        chosen = [bucket[k] for k in rng.choice(len(bucket), args.batch_size, replace=False)]
        terms = loss_terms(net, chosen)
        loss = terms["energy"] + args.strand_penalty * terms["stranding"] + args.supervised * terms["ce"]
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        history["step"].append(step)
        history["loss"].append(loss.item())
        for key, value in terms.items():
            history[key].append(value.item())
        if step % args.val_every == 0 or step == args.steps:
            gap = validation_gap(net, val_sets)
            val["step"].append(step)
            val["gap"].append(gap)
            if gap < best:
                best = gap
                torch.save(net.state_dict(), args.out)
            bar.set_postfix(loss=f"{np.mean(history['loss'][-50:]):.3f}", val_gap=f"{gap:.4f}")
    train_s = time.perf_counter() - t0 - label_s
    meta = {
        "command": command,
        "seed": args.seed,
        "best_val_gap": best,
        "label_s": label_s,
        "train_s": train_s,
        "args": {k: str(v) for k, v in vars(args).items()},
    }
    args.out.with_suffix(".json").write_text(json.dumps(meta, indent=2) + "\n")
    plot(history, val, args.plot)
    print(
        f"weights: {args.out} (best validation gap to the optimum {best:.4f}); labels {label_s:.0f} s, "
        f"training {train_s:.0f} s; loss curve: {args.plot}"
    )
    return 0


def plot(history: dict[str, list[float]], val: dict[str, list[float]], path: Path) -> None:
    """Training loss terms (smoothed) and the validation gap, one figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def smooth(v: list[float], k: int = 50) -> np.ndarray:
        return np.convolve(v, np.ones(k) / k, mode="valid") if len(v) >= k else np.asarray(v)

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for key in ("loss", "energy", "ce"):
        y = smooth(history[key])
        a.plot(history["step"][len(history["step"]) - len(y) :], y, label=key)
    a.set_yscale("log")
    a.set_xlabel("step")
    a.set_title("training loss (moving mean of 50)")
    a.legend()
    b.plot(val["step"], np.asarray(val["gap"]) * 100, marker="o")
    b.set_xlabel("step")
    b.set_ylabel("gap to optimum (%)")
    b.set_title("validation: 3 and 5 robots, fitted and paper models")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
