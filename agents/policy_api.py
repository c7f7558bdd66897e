"""The trained navigation policy as one plain function, for use outside this simulator.

    from agents.policy_api import load_policy
    act = load_policy()                      # the shipped RTD3 actor
    v_cmd, omega_cmd = act(ranges, goal_distance, goal_angle, v, omega)

Needs only torch and NumPy: no Zenoh, no PyBullet. The raw ranges go through
`agents.observation` -- the very reduction (30 sector minima) and normalisation that the agents
and the training environment use -- so the policy sees here exactly what it saw in training.
As in the agents, a target well off the heading is first turned to on the spot
(`agents.turn_first`), and the command then passes the safety shield (`agents.shield`);
`load_policy(shield=False, turn_first=False)` gives the bare actor.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch

from agents.observation import Observation
from agents.rtd3.networks import build, to_command
from agents.shield import SafetyShield
from agents.turn_first import TurnFirst

#: The shipped actor, trained by `dream train policy` (command and seed in docs/policy.md).
DEFAULT_WEIGHTS = Path(__file__).resolve().parent / "rtd3" / "weights" / "rtd3_actor.pt"

Act = Callable[[np.ndarray | Sequence[float], float, float, float, float], tuple[float, float]]


def load_actor(weights_path: str | Path | None = None) -> torch.nn.Module:
    """The actor network of an actor file (`{"arch": ..., "state_dict": ...}`), in eval mode."""
    path = Path(weights_path) if weights_path is not None else DEFAULT_WEIGHTS
    if not path.is_file():
        raise FileNotFoundError(f"no policy weights at {path}")
    state = torch.load(path, map_location="cpu", weights_only=True)
    actor, _ = build(state.get("arch", "rtd3"))
    actor.load_state_dict(state["state_dict"])
    return actor.eval()


def observation_policy(
    actor: torch.nn.Module, shield: bool = True, turn_first: bool = True
) -> Callable[[Observation], tuple[float, float]]:
    """The actor as `command(obs) -> (v_cmd, omega_cmd)` on an SI `Observation`: the one path from an
    observation to a command. With `turn_first` a target well off the heading is turned to on the
    spot; with `shield` the command then passes the safety shield."""
    actor.eval()
    guard = SafetyShield() if shield else None
    align = TurnFirst() if turn_first else None

    def command(obs: Observation) -> tuple[float, float]:
        with torch.no_grad():
            a = actor(torch.from_numpy(obs.vector()).unsqueeze(0))[0].numpy()
        v, omega = to_command(a) if align is None else align(obs, to_command(a))
        return (v, omega) if guard is None else guard.filter(obs, v, omega)

    return command


def load_policy(weights_path: str | Path | None = None, shield: bool = True, turn_first: bool = True) -> Act:
    """Load an actor (default: the shipped RTD3 weights) and return `act`.

    `act(ranges, goal_distance, goal_angle, v, omega) -> (v_cmd, omega_cmd)`, all SI units:
    `ranges` the 180 raw lidar ranges in metres over 180°, from the robot's right (-90°) to its
    left (+90°), non-finite readings treated as 0 m; `goal_distance` in metres; `goal_angle` in
    radians relative to the heading, positive to the left; `v` (m/s) and `omega` (rad/s) the
    current velocities. Returns v_cmd in [0, 0.5] m/s and omega_cmd in [-1, 1] rad/s.
    With `turn_first` (the default) a goal more than 1 rad off the heading is turned to on the spot
    first; with `shield` (the default) a command that would drive into a return the lidar sees is
    replaced by the nearest clear one.
    """
    command = observation_policy(load_actor(weights_path), shield, turn_first)

    def act(
        ranges: np.ndarray | Sequence[float], goal_distance: float, goal_angle: float, v: float, omega: float
    ) -> tuple[float, float]:
        return command(Observation.from_raw(ranges, goal_distance, goal_angle, v, omega))

    return act
