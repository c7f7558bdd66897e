"""The navigation stack: controllers (`Controller(observation) -> (v, omega)`) and the wrappers the
agents put round them, in one visible order (`navigation`):

    Shielded(Recovering(Turning(Actor(weights)), ReactivePolicy()), SafetyShield(dt)[, Passage()])

the learned actor; turning on the spot first toward a target well off the heading
(`agents.turn_first`); the classical controller taking over after a stall (`agents.recovery`); the
safety shield over whichever of them drives (`agents.shield`); and, where the robot drives a route
(`agents.planner`), a local planner that drives in a gap (`agents.passage`). The observation is
built once a tick, from the scan with its own ray geometry (`Observation.from_scan`), and handed
down the stack.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import torch

from agents.observation import Controller, Observation
from agents.passage import Passage
from agents.reactive import ReactivePolicy
from agents.recovery import Recovering
from agents.rtd3.networks import build, to_command
from agents.shield import P3DX, Footprint, SafetyShield
from agents.turn_first import TurnFirst
from base.platform import DT, Ramp

#: The shipped actor, trained by `dream train policy` (command and seed in docs/policy.md).
DEFAULT_WEIGHTS = Path(__file__).resolve().parent / "rtd3" / "weights" / "rtd3_actor.pt"


def load_actor(weights_path: str | Path | None = None) -> torch.nn.Module:
    """The actor network of an actor file (`{"arch": ..., "state_dict": ...}`), in eval mode."""
    path = Path(weights_path) if weights_path is not None else DEFAULT_WEIGHTS
    if not path.is_file():
        raise FileNotFoundError(f"no policy weights at {path}")
    state = torch.load(path, map_location="cpu", weights_only=True)
    actor, _ = build(state.get("arch", "rtd3"))
    actor.load_state_dict(state["state_dict"])
    return actor.eval()


@dataclass
class Actor:
    """The trained actor network as a controller."""

    net: torch.nn.Module

    def __call__(self, obs: Observation) -> tuple[float, float]:
        with torch.no_grad():
            a = self.net(torch.from_numpy(obs.vector()).unsqueeze(0))[0].numpy()
        return to_command(a)


@dataclass
class Turning:
    """`inner`, turning on the spot first toward a target well off the heading."""

    inner: Controller
    rule: TurnFirst = field(default_factory=TurnFirst)

    def __call__(self, obs: Observation) -> tuple[float, float]:
        return self.rule(obs, self.inner(obs))


@dataclass
class Shielded:
    """`inner`'s command, or the nearest one the safety shield finds clear; with `passage`, in a gap,
    the passage planner's (`agents.passage`)."""

    inner: Controller
    shield: SafetyShield = field(default_factory=SafetyShield)
    passage: Passage | None = None

    def __call__(self, obs: Observation) -> tuple[float, float]:
        command = self.shield.filter(obs, *self.inner(obs))
        return command if self.passage is None else self.passage(obs, self.shield, command)


def navigation(
    policy: str,
    weights: str | None = None,
    dt: float = DT,
    ramp: Ramp | None = None,
    lidar_error: float = 0.0,
    peer_error: float = 0.0,
    footprint: Footprint = P3DX,
    passage: bool = False,
) -> Controller:
    """One robot's controller (it keeps state): `rtd3`, the shipped actor (or `weights`) with its
    recovery behind the shield and, with `passage`, the passage planner for gaps, or
    `reactive`, the classical baseline alone. `dt`: the mission's tick; `ramp`, `lidar_error`,
    `peer_error` and `footprint`: the robot's acceleration limits, its lidar's error, how far off the
    robots' estimates of each other may be and the robot's shape, which the shield allows for
    (`agents.shield`)."""
    if policy == "rtd3":
        shield = SafetyShield(dt=dt, ramp=ramp, error=lidar_error, peer_error=peer_error, footprint=footprint)
        inner = Recovering(Turning(Actor(load_actor(weights))), ReactivePolicy())
        return Shielded(inner, shield, Passage() if passage else None)
    if policy == "reactive":
        return ReactivePolicy()
    raise ValueError(f"unknown policy {policy!r}")
