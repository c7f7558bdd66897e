"""The TD3 update, top to bottom: twin critics, target policy smoothing, delayed actor and targets.

The actor trains with its dropout on (it is a regulariser of the policy gradient); it acts, and
the target actor bootstraps, in eval mode, so that the targets are deterministic.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from agents.rtd3.buffers import Batch
from agents.rtd3.networks import TwinCritic


@dataclass
class TD3Config:
    gamma: float = 0.99
    """discount"""
    tau: float = 0.005
    """Polyak factor of the target networks"""
    policy_noise: float = 0.2
    """std of the noise added to the target action (target policy smoothing)"""
    noise_clip: float = 0.5
    """the target noise is clipped to +-this"""
    policy_delay: int = 2
    """the actor and the targets move every this many critic updates"""
    actor_lr: float = 3e-4
    critic_lr: float = 1e-3


class TD3:
    """Actor, twin critic, their targets and optimisers; `update(batch)` is one TD3 step."""

    def __init__(self, actor: nn.Module, critic: TwinCritic, config: TD3Config = TD3Config()) -> None:
        self.config = config
        self.actor, self.critic = actor, critic
        self.actor_target = copy.deepcopy(actor).eval()
        self.critic_target = copy.deepcopy(critic)
        for p in (*self.actor_target.parameters(), *self.critic_target.parameters()):
            p.requires_grad_(False)
        self.actor_opt = torch.optim.Adam(actor.parameters(), lr=config.actor_lr)
        self.critic_opt = torch.optim.Adam(critic.parameters(), lr=config.critic_lr)
        self.updates = 0

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        self.actor.eval()
        return self.actor(obs)

    def update(self, batch: Batch) -> dict[str, float]:
        c = self.config
        with torch.no_grad():
            noise = (torch.randn_like(batch.actions) * c.policy_noise).clamp(-c.noise_clip, c.noise_clip)
            next_actions = (self.actor_target(batch.next_obs) + noise).clamp(-1.0, 1.0)
            q1_next, q2_next = self.critic_target(batch.next_obs, next_actions)
            target = batch.rewards + c.gamma * (1.0 - batch.dones) * torch.min(q1_next, q2_next).squeeze(-1)
        q1, q2 = self.critic(batch.obs, batch.actions)
        critic_loss = F.mse_loss(q1.squeeze(-1), target) + F.mse_loss(q2.squeeze(-1), target)
        self.critic_opt.zero_grad()
        critic_loss.backward()
        self.critic_opt.step()
        self.updates += 1
        info = {"critic_loss": critic_loss.item(), "q": q1.mean().item()}

        if self.updates % c.policy_delay == 0:
            self.actor.train()
            actor_loss = -self.critic.q1(batch.obs, self.actor(batch.obs)).mean()
            self.actor_opt.zero_grad()
            actor_loss.backward()
            self.actor_opt.step()
            polyak(self.actor, self.actor_target, c.tau)
            polyak(self.critic, self.critic_target, c.tau)
            info["actor_loss"] = actor_loss.item()
        return info

    def state_dict(self) -> dict:
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict) -> None:
        for name in ("actor", "critic", "actor_target", "critic_target", "actor_opt", "critic_opt"):
            getattr(self, name).load_state_dict(state[name])
        self.updates = int(state["updates"])


@torch.no_grad()
def polyak(source: nn.Module, target: nn.Module, tau: float) -> None:
    for p, tp in zip(source.parameters(), target.parameters()):
        tp.lerp_(p, tau)
