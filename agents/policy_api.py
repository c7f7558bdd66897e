"""The trained navigation policy as one plain function, for use outside this simulator.

    from agents.policy_api import load_policy
    act = load_policy()                      # the shipped RTD3 actor
    v_cmd, omega_cmd = act(ranges, goal_distance, goal_angle, v, omega)

Needs only torch and NumPy: no Zenoh, no PyBullet. The raw ranges go through
`agents.observation` -- the very reduction (30 sector minima) and normalisation that the agents
and the training environment use -- so the policy sees here exactly what it saw in training.
As in the agents, a target well off the heading is first turned to on the spot
(`agents.turn_first`), and the command then passes the safety shield (`agents.shield`);
`load_policy(shield=False, turn_first=False)` gives the bare actor, and
`load_policy(footprint=Footprint("disc", radius=0.25))` a shield for a robot of another shape.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch

from agents.controller import Actor, Shielded, Turning, load_actor
from agents.observation import Controller, Observation
from agents.passage import Passage
from agents.shield import P3DX, Footprint, SafetyShield
from base.platform import Ramp

Act = Callable[[np.ndarray | Sequence[float], float, float, float, float], tuple[float, float]]


def observation_policy(
    actor: torch.nn.Module,
    shield: bool = True,
    turn_first: bool = True,
    ramp: Ramp | None = None,
    lidar_error: float = 0.0,
    footprint: Footprint = P3DX,
    passage: bool = False,
) -> Controller:
    """The actor as a controller on an SI `Observation`, as the agents stack it: with `turn_first` a
    target well off the heading is turned to on the spot; with `shield` the command then passes the
    safety shield (which allows for the robot's acceleration limits `ramp`, its lidar's error and its
    shape, `footprint`), and with `passage` too the passage planner drives in a gap (`agents.passage`)."""
    command: Controller = Actor(actor.eval())
    if turn_first:
        command = Turning(command)
    if not shield:
        return command
    guard = SafetyShield(ramp=ramp, error=lidar_error, footprint=footprint)
    return Shielded(command, guard, Passage() if passage else None)


def load_policy(
    weights_path: str | Path | None = None,
    shield: bool = True,
    turn_first: bool = True,
    footprint: Footprint = P3DX,
    passage: bool = False,
) -> Act:
    """Load an actor (default: the shipped RTD3 weights) and return `act`.

    `act(ranges, goal_distance, goal_angle, v, omega) -> (v_cmd, omega_cmd)`, all SI units:
    `ranges` the 180 raw lidar ranges in metres over 180°, from the robot's right (-90°) to its
    left (+90°), non-finite readings treated as 0 m; `goal_distance` in metres; `goal_angle` in
    radians relative to the heading, positive to the left; `v` (m/s) and `omega` (rad/s) the
    current velocities. Returns v_cmd in [-0.2, 0.5] m/s (below 0: the shield or the passage planner
    backing off) and omega_cmd in [-1, 1] rad/s.
    With `turn_first` (the default) a goal more than 1 rad off the heading is turned to on the spot
    first; with `shield` (the default) a command that would drive into a return the lidar sees is
    replaced by the nearest clear one; with `passage` too, in a gap, the passage planner drives
    (`agents.passage`: it needs a waypoint that a gap leads to, such as a route's). `footprint`: the
    shape of the robot it drives (default: the P3-DX box it was trained on; e.g.
    `Footprint("disc", radius=0.25)` for a round robot).
    """
    command = observation_policy(load_actor(weights_path), shield, turn_first, footprint=footprint, passage=passage)

    def act(
        ranges: np.ndarray | Sequence[float], goal_distance: float, goal_angle: float, v: float, omega: float
    ) -> tuple[float, float]:
        return command(Observation.from_raw(ranges, goal_distance, goal_angle, v, omega))

    return act
