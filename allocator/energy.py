"""Planning energy models: what a journey robot -> goal -> dock is expected to cost.

The paper's model is E_ij = d_ij * battery_straight + theta_ij * battery_turn with
battery_straight = 10, battery_turn = 1.25 * battery_straight, d normalised by the arena diagonal
and theta the heading change. The same linear form, with coefficients per metre, per radian and
per second of idle time fitted to what the PyBaMM batteries drew, is the default for planning.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from base.platform import wrap_angle

PAPER_STRAIGHT = 10.0
PAPER_TURN = 1.25 * PAPER_STRAIGHT
#: The shipped fit, written by `dream bench energy` (its command is inside the file).
FITTED_PATH = Path(__file__).resolve().parent / "fitted_energy.json"
MODELS = ("fitted", "paper")


@dataclass(frozen=True)
class Leg:
    """One leg of a journey: turn, drive straight, and (optionally) wait at the end."""

    distance_m: float
    turn_rad: float
    idle_s: float = 0.0


def legs(x: float, y: float, yaw: float, waypoints: list[tuple[float, float]]) -> list[Leg]:
    """Turn-then-drive legs from pose (x, y, yaw) through `waypoints`."""
    out = []
    for wx, wy in waypoints:
        d = math.hypot(wx - x, wy - y)
        heading = math.atan2(wy - y, wx - x) if d > 1e-9 else yaw
        out.append(Leg(d, abs(wrap_angle(heading - yaw))))
        x, y, yaw = wx, wy, heading
    return out


@dataclass(frozen=True)
class EnergyModel:
    """E = per_m * distance + per_rad * turning + per_s * idle time, summed over legs.

    `distance_scale` divides distances first (the paper normalises by the arena diagonal). The
    time a robot spends driving is paid for in per_m and per_rad; per_s prices waiting.
    """

    name: str
    per_m: float
    per_rad: float
    per_s: float = 0.0
    distance_scale: float = 1.0
    unit: str = "Wh"

    def leg(self, leg: Leg) -> float:
        return self.per_m * leg.distance_m / self.distance_scale + self.per_rad * leg.turn_rad + self.per_s * leg.idle_s

    def journey(self, x: float, y: float, yaw: float, waypoints: list[tuple[float, float]]) -> float:
        return sum(self.leg(leg) for leg in legs(x, y, yaw, waypoints))


def paper_model(arena: float = 10.0) -> EnergyModel:
    """The paper's constants, distances normalised by the diagonal of a square arena."""
    return EnergyModel("paper", PAPER_STRAIGHT, PAPER_TURN, 0.0, distance_scale=arena * math.sqrt(2), unit="units")


def fitted_model(path: Path = FITTED_PATH) -> EnergyModel:
    """The model fitted to the PyBaMM batteries' draw: the default for planning."""
    data = json.loads(path.read_text())
    return EnergyModel("fitted", data["per_m"], data["per_rad"], data["per_s"])


def energy_model(name: str, arena: float = 10.0) -> EnergyModel:
    """`--energy-model fitted|paper`."""
    if name == "fitted":
        return fitted_model()
    if name == "paper":
        return paper_model(arena)
    raise ValueError(f"unknown energy model {name!r}; choose from {MODELS}")
