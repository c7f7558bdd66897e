"""Every allocator by name: what `dream eval allocator` compares and `--allocator NAME` picks."""

from __future__ import annotations

from pathlib import Path

from allocator.auction import AuctionAllocator
from allocator.baselines import Allocator, GreedyAllocator, OptimalAllocator, RandomAllocator

METHODS = ("random", "greedy", "optimal", "auction", "hungarian", "gnn")


def make_allocator(name: str, seed: int = 0, weights: Path | None = None) -> Allocator:
    """The allocator called `name`; `seed` drives the random one, `weights` the GNN's (default: shipped)."""
    if name == "random":
        return RandomAllocator(seed)
    if name == "greedy":
        return GreedyAllocator()
    if name == "optimal":
        return OptimalAllocator()
    if name == "auction":
        return AuctionAllocator()
    if name == "hungarian":
        from allocator.gnn import DecoderAllocator  # (beside the decode it shares: that module loads torch)

        return DecoderAllocator()
    if name == "gnn":
        from allocator.gnn import WEIGHTS, GNNAllocator  # torch is imported only when the GNN is asked for

        return GNNAllocator(weights or WEIGHTS)
    raise ValueError(f"unknown allocator {name!r}; choose from {METHODS}")
