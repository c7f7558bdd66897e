"""Turn on the spot toward a target well off the heading, then let the policy drive.

The RTD3 actor never turns in place. With its next target behind it (at the start of a journey, or
after a goal, where the next one often lies the other way) it drives an arc at full speed, and in a
fleet arena the arc can swing it round the far side of an obstacle: 16.2 m driven for a 13.7 m
journey in one layout (`tests/test_turn_first.py`). After swerving round a teammate it often keeps
going the way it was pushed. Nobody planned those metres: the planner prices a journey as
turn-then-drive legs (`allocator.energy`), and the drawn Wh followed the policy's arcs rather than
the plan (docs/battery.md). A differential-drive robot can turn where it stands. So a target more
than `start` radians off the heading is turned to at full rate, until it lies within `stop`:

- at the start of each leg (a new target), and within `near` metres of the target (layouts keep
  0.75 m free round every goal and home; an exploration target may lie nearer an obstacle);
- mid-leg once per leg, and only after the policy has driven `rest` ticks on its own. Going round
  an obstacle can take the policy well off the bearing, and turning it back there fights its
  detour: turned back whenever 1 rad off, robots timed out 5 of 200 evaluation arenas instead of 1;
  with the rest but no limit per leg, among four robots 11 of 400 validation robot-episodes timed
  out and 6 touched, against 10 and 4 without turning first (docs/policy.md, "Turning first");
- whenever the robot stands turning to and fro, the target off by more than `stop`: `stall_ticks`
  ticks in a row slower than `stall_speed`, its turn reversing `stall_flips` times over them. The
  actor does that near obstacles with its target 0.6-0.95 rad off, just under `start`: it stood so
  for 10 s, until the recovery took over, in the scene of `tests/test_turn_first.py`. Turned to the
  target it sees another scene, and drives on.

The command still passes the safety shield after this, which vetoes a turn that would sweep a
corner into something. A turn that `max_turn` ticks have not finished is being vetoed so, and is
given up: the policy then drives `rest` ticks before any turn. Without that a robot beside an
obstacle that lay between it and its target asked for the same blocked turn for good (exploring,
3 robots, seed 0: 3 of 10 missions had a robot stuck so, and 570 s on the spot in one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from agents.observation import Observation
from base.platform import OMEGA_MAX

#: rad/s: a turn slower than this (a tenth of the fastest) holds the heading, whichever its sign, and
#: does not count as reversing one the other way
FLIP_RATE = 0.1


@dataclass
class TurnFirst:
    """`command(obs, policy_command) -> command`, one per robot (it keeps state)."""

    start: float = 1.0  # rad: a target further off the heading is turned to first (57°)
    stop: float = 0.3  # rad: ...until it lies within this; the gap keeps it from chattering
    near: float = 0.75  # m: this close to the target, turn to it whenever it is off by `start`
    rest: int = 30  # ticks the policy drives undisturbed after each turn, mid-leg
    mid_leg: int = 1  # turns mid-leg (beyond `near`) at most, per leg
    new_target: float = 0.5  # m: a target further than the last one by this much is a new leg
    max_turn: int = 40  # ticks: a turn not done by then is given up (the largest takes 29)
    # standing and turning to and fro, the target off by `stop`, for this long (1 s) before it is
    # turned to: the actor's dither reverses its turn every 1-3 ticks (tests/test_turn_first.py)
    stall_ticks: int = 10
    stall_speed: float = 0.05  # m/s: slower than this is standing (a tenth of full speed)
    stall_flips: int = 3  # reversals of the turn over those ticks that make it to and fro
    turning: bool = field(default=False, init=False)
    leg_start: bool = field(default=True, init=False)  # no metre of this leg driven yet
    since_turn: int = field(default=0, init=False)  # ticks since the last turn ended
    mid_leg_left: int = field(default=0, init=False)  # mid-leg turns this leg may still make
    turn_ticks: int = field(default=0, init=False)  # ticks the turn under way has lasted
    hold: int = field(default=0, init=False)  # ticks the policy still drives after a turn given up
    _last: float = field(default=math.inf, init=False)  # the target's distance a tick ago
    _still: int = field(default=0, init=False)  # ticks in a row standing, the target off by `stop`
    _flips: int = field(default=0, init=False)  # reversals of the turn over those ticks
    _sign: float = field(default=0.0, init=False)  # the way it last turned over them (0: not yet)

    def __post_init__(self) -> None:
        self.mid_leg_left = self.mid_leg

    def __call__(self, obs: Observation, command: tuple[float, float]) -> tuple[float, float]:
        if obs.goal_distance > self._last + self.new_target:
            self.leg_start, self.mid_leg_left = True, self.mid_leg
        self._last = obs.goal_distance
        self.watch(obs)
        if self.turning:
            self.turn_ticks += 1
            if abs(obs.goal_angle) < self.stop:
                self.turning = False
            elif self.turn_ticks > self.max_turn:  # vetoed all along: let the policy find a way
                self.turning, self.hold = False, self.rest
        elif self.hold > 0:
            self.hold -= 1
        elif self._still >= self.stall_ticks and self._flips >= self.stall_flips:  # it dithers
            self.turning, self.turn_ticks = True, 0
        elif abs(obs.goal_angle) > self.start:
            if self.leg_start or obs.goal_distance < self.near:
                self.turning = True
            elif self.since_turn >= self.rest and self.mid_leg_left > 0:
                self.turning, self.mid_leg_left = True, self.mid_leg_left - 1
            self.turn_ticks = 0
        self.leg_start = self.leg_start and self.turning
        if self.turning:  # its own turn is no dither
            self._still = self._flips = 0
        self.since_turn = 0 if self.turning else self.since_turn + 1
        return (0.0, math.copysign(OMEGA_MAX, obs.goal_angle)) if self.turning else command

    def watch(self, obs: Observation) -> None:
        """Count the ticks in a row the robot stands with the target off by `stop`, and the reversals
        of its turn over them."""
        if abs(obs.v) >= self.stall_speed or abs(obs.goal_angle) <= self.stop:
            self._still, self._flips, self._sign = 0, 0, 0.0
            return
        self._still += 1
        if abs(obs.omega) > FLIP_RATE:
            sign = math.copysign(1.0, obs.omega)
            self._flips += sign == -self._sign
            self._sign = sign
