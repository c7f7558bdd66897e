"""The RTD3 actor and twin critics, and the plain TD3 800/600 networks of the ablation baseline.

RTD3's actor is small on purpose (the paper's claim: a fraction of TD3's 800/600 actor), with
LayerNorm and dropout against overfitting to the few arenas it trains in.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from agents.observation import SECTORS
from base.platform import OMEGA_MAX, V_MAX

OBS_DIM = SECTORS + 4
ACT_DIM = 2


def to_command(action: np.ndarray) -> tuple[float, float]:
    """An actor output in [-1, 1]^2 -> (v, omega) in SI units: v = v_max(a0 + 1)/2 (forward only), omega = omega_max a1."""
    a0, a1 = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    return float(V_MAX * (a0 + 1.0) / 2.0), float(OMEGA_MAX * a1)


def from_command(v: float, omega: float) -> np.ndarray:
    """(v, omega) in SI units -> the env's action in [-1, 1]^2 (the inverse of `to_command`)."""
    return np.array([2.0 * v / V_MAX - 1.0, omega / OMEGA_MAX], dtype=np.float32)


class Actor(nn.Module):
    """RTD3 actor: 34 -> 256 -> 128 -> 2, LayerNorm, ReLU and dropout after each hidden layer, tanh out."""

    def __init__(self, obs_dim: int = OBS_DIM, act_dim: int = ACT_DIM, dropout: float = 0.2) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(obs_dim, 256),
            nn.LayerNorm(256),
            nn.ReLU(),
            nn.Dropout(dropout),
            nn.Linear(256, 128),
            nn.LayerNorm(128),
            nn.ReLU(),
            nn.Dropout(dropout),
            nn.Linear(128, act_dim),
            nn.Tanh(),
        )

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)


class QHead(nn.Module):
    """One RTD3 critic: a state path and a 256-unit action path, concatenated, then to one Q.

    Every layer is an ordinary trained module: no weight is read through `.data` or detached.
    """

    def __init__(self, obs_dim: int = OBS_DIM, act_dim: int = ACT_DIM) -> None:
        super().__init__()
        self.state = nn.Sequential(nn.Linear(obs_dim, 256), nn.ReLU())
        self.action = nn.Sequential(nn.Linear(act_dim, 256), nn.ReLU())
        self.head = nn.Sequential(nn.Linear(512, 128), nn.ReLU(), nn.Linear(128, 1))

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return self.head(torch.cat([self.state(obs), self.action(act)], dim=-1))


class TwinCritic(nn.Module):
    """Two independent Q heads; TD3 trains both and bootstraps from their minimum."""

    def __init__(self, q1: nn.Module, q2: nn.Module) -> None:
        super().__init__()
        self.q1, self.q2 = q1, q2

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.q1(obs, act), self.q2(obs, act)


class TD3Actor(nn.Module):
    """Plain TD3 actor: 800 -> 600 hidden units, ReLU, tanh out."""

    def __init__(self, obs_dim: int = OBS_DIM, act_dim: int = ACT_DIM) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(obs_dim, 800), nn.ReLU(), nn.Linear(800, 600), nn.ReLU(), nn.Linear(600, act_dim), nn.Tanh()
        )

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)


class TD3QHead(nn.Module):
    """Plain TD3 critic: (state, action) concatenated at the input, 800 -> 600 -> 1."""

    def __init__(self, obs_dim: int = OBS_DIM, act_dim: int = ACT_DIM) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(obs_dim + act_dim, 800), nn.ReLU(), nn.Linear(800, 600), nn.ReLU(), nn.Linear(600, 1)
        )

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([obs, act], dim=-1))


def build(arch: str = "rtd3") -> tuple[nn.Module, TwinCritic]:
    """Actor and twin critic of an architecture: "rtd3" or "td3" (800/600)."""
    if arch == "rtd3":
        return Actor(), TwinCritic(QHead(), QHead())
    if arch == "td3":
        return TD3Actor(), TwinCritic(TD3QHead(), TD3QHead())
    raise ValueError(f"unknown architecture {arch!r}: use 'rtd3' or 'td3'")


def parameter_count(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def parameter_counts(arch: str = "rtd3") -> dict[str, int]:
    """{"actor_params": ..., "critic_params": ...} (both critics together) of an architecture."""
    actor, critic = build(arch)
    return {"actor_params": parameter_count(actor), "critic_params": parameter_count(critic)}
