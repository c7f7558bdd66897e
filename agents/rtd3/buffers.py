"""Replay buffers: uniform, and the paper's Reward Categorized Replay Buffer (RCRB).

The RCRB keeps transitions in three buffers by reward: B+ the goal rewards, B- the collision
penalties, B0 the per-tick rewards v - |omega| (whose range [-omega_max, v_max] the default
thresholds lie outside). The paper's batch split is proportional to the buffers' sizes, which is
uniform sampling made exact (stratified); the balanced split instead gives each non-empty buffer
the same share, so that the rare goal and collision transitions are seen far more often.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch


class Batch(NamedTuple):
    obs: torch.Tensor  # (b, obs_dim) float32
    actions: torch.Tensor  # (b, act_dim) float32
    rewards: torch.Tensor  # (b,) float32
    next_obs: torch.Tensor  # (b, obs_dim) float32
    dones: torch.Tensor  # (b,) float32, 1 where the episode terminated (not a time-out)


_FIELDS = ("obs", "actions", "rewards", "next_obs", "dones")


class ReplayBuffer:
    """A ring buffer of transitions, sampled uniformly with replacement."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int) -> None:
        self.capacity = capacity
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.actions = np.zeros((capacity, act_dim), np.float32)
        self.rewards = np.zeros(capacity, np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.dones = np.zeros(capacity, np.float32)
        self.pos = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        done: bool,
        key: float | None = None,
    ) -> None:
        """Store a transition (`key` is for the categorized buffer's interface and ignored here)."""
        i = self.pos
        self.obs[i], self.actions[i], self.rewards[i] = obs, action, reward
        self.next_obs[i], self.dones[i] = next_obs, float(done)
        self.pos = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def indices(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return rng.integers(0, self.size, n)

    def take(self, idx: np.ndarray) -> tuple[np.ndarray, ...]:
        return self.obs[idx], self.actions[idx], self.rewards[idx], self.next_obs[idx], self.dones[idx]

    def sample(self, b: int, rng: np.random.Generator) -> Batch:
        if self.size == 0:
            raise ValueError("cannot sample from an empty buffer")
        return to_batch(self.take(self.indices(b, rng)))

    def state_dict(self) -> dict:
        """The stored transitions as tensors (loadable with `torch.load(weights_only=True)`)."""
        n = self.size
        state: dict = {name: torch.from_numpy(getattr(self, name)[:n].copy()) for name in _FIELDS}
        state["pos"] = self.pos
        return state

    def load_state_dict(self, state: dict) -> None:
        n = len(state["rewards"])
        if n > self.capacity:
            raise ValueError(f"{n} stored transitions do not fit a buffer of {self.capacity}")
        for name in _FIELDS:
            getattr(self, name)[:n] = state[name].numpy()
        self.size, self.pos = n, int(state["pos"])


def to_batch(parts: tuple[np.ndarray, ...]) -> Batch:
    return Batch(*(torch.from_numpy(np.ascontiguousarray(p)) for p in parts))


def proportional_split(sizes: tuple[int, int, int], b: int) -> tuple[int, int, int]:
    """The paper's split of a batch of `b` over (B+, B0, B-) of the given sizes.

    n+ = floor(len(B+)/N*b), n0 = floor(len(B0)/N*b), n- = b - n+ - n0. Where B- is empty the
    rounding remainder n- goes to the larger of B0 and B+ instead, so that no sample is asked of
    an empty buffer.
    """
    total = sum(sizes)
    if total == 0:
        raise ValueError("cannot split a batch over empty buffers")
    n_pos = sizes[0] * b // total
    n_zero = sizes[1] * b // total
    n_neg = b - n_pos - n_zero
    if sizes[2] == 0 and n_neg:
        if sizes[1] >= sizes[0]:
            n_zero += n_neg
        else:
            n_pos += n_neg
        n_neg = 0
    return n_pos, n_zero, n_neg


def balanced_split(sizes: tuple[int, int, int], b: int) -> tuple[int, int, int]:
    """An equal share of `b` for each non-empty buffer; the remainder goes to B0 (or the first non-empty)."""
    full = [i for i, n in enumerate(sizes) if n > 0]
    if not full:
        raise ValueError("cannot split a batch over empty buffers")
    counts = [0, 0, 0]
    for i in full:
        counts[i] = b // len(full)
    counts[1 if sizes[1] > 0 else full[0]] += b - sum(counts)
    return counts[0], counts[1], counts[2]


class CategorizedReplayBuffer:
    """B+, B0, B- by reward (`reward > high`, in between, `reward < low`), each its own ring buffer."""

    def __init__(
        self,
        capacity: int,
        obs_dim: int,
        act_dim: int,
        split: str = "proportional",
        high: float = 1.0,
        low: float = -1.0,
    ) -> None:
        if split not in ("proportional", "balanced"):
            raise ValueError(f"split must be 'proportional' or 'balanced', not {split!r}")
        self.parts = tuple(ReplayBuffer(capacity, obs_dim, act_dim) for _ in range(3))
        self.split = proportional_split if split == "proportional" else balanced_split
        self.high, self.low = high, low

    def __len__(self) -> int:
        return sum(len(p) for p in self.parts)

    def sizes(self) -> tuple[int, int, int]:
        return len(self.parts[0]), len(self.parts[1]), len(self.parts[2])

    def category(self, reward: float) -> int:
        """0 for B+, 1 for B0, 2 for B-."""
        return 0 if reward > self.high else 2 if reward < self.low else 1

    def add(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        done: bool,
        key: float | None = None,
    ) -> None:
        """Store a transition in the buffer of `key`, by default its reward (with reward shaping on,
        pass the unshaped reward: the categories are goal, collision and the rest)."""
        self.parts[self.category(reward if key is None else key)].add(obs, action, reward, next_obs, done)

    def sample(self, b: int, rng: np.random.Generator) -> Batch:
        counts = self.split(self.sizes(), b)
        chunks = [p.take(p.indices(n, rng)) for p, n in zip(self.parts, counts) if n > 0]
        return to_batch(tuple(np.concatenate(cols) for cols in zip(*chunks)))

    def state_dict(self) -> dict:
        return {"parts": [p.state_dict() for p in self.parts]}

    def load_state_dict(self, state: dict) -> None:
        for p, s in zip(self.parts, state["parts"]):
            p.load_state_dict(s)


def make_buffer(kind: str, capacity: int, obs_dim: int, act_dim: int) -> ReplayBuffer | CategorizedReplayBuffer:
    """ "uniform", "categorized" (the paper's proportional split) or "balanced"."""
    if kind == "uniform":
        return ReplayBuffer(capacity, obs_dim, act_dim)
    if kind == "categorized":
        return CategorizedReplayBuffer(capacity, obs_dim, act_dim, "proportional")
    if kind == "balanced":
        return CategorizedReplayBuffer(capacity, obs_dim, act_dim, "balanced")
    raise ValueError(f"unknown buffer {kind!r}: use 'categorized', 'balanced' or 'uniform'")
