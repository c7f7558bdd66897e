"""A local planner for gaps: where obstacles are near at both sides of the way to the waypoint, it picks
the command itself, by a dynamic-window search over the footprint.

In a field of thin cylinders whose gaps are the robot's width + 10 cm (`world.scenario.DENSE`) the
actor, trained in the open, comes to a gap's mouth askew and asks to turn; the shield, keeping its
6 cm margin, vetoes it, and the robot stands or wanders at the field's edge (`dream eval policy
--setting dense --no-passage`: 30 % of 50 arenas). Navigation stacks answer tight places with
a local planner that rolls candidate commands forward and scores them (the dynamic window approach,
Fox, Burgard and Thrun 1997; ROS's DWA and DWB controllers). This one rolls every command of
`SPEEDS` × `TURNS` forward for `HORIZON` s as the robot would follow it (the shield's `Ramp`, then
braked to a stop), keeps those whose footprint stays `MARGIN` from the returns and the robots near
(or no closer than it is now), and takes the one whose end comes nearest the waypoint, heading for
it, with room to spare. A second of look-ahead sees whether the box fits through a gap before it is
driven in; the shield's 0.3 s does not.

It takes over only where returns lie within `TIGHT` of the footprint at both sides of the way to the
waypoint (a gap), and hands back after `HOLD` ticks with none within `OPEN`: the policy drives
wherever else. Where no command moves it on (a corner the turn it needs would sweep into) it backs
straight off for `BACK_TICKS` and looks again, as a stack's recovery behaviour does. It needs a
waypoint that a gap leads to, as a route's is (`agents.planner`): scoring headway toward a target
hidden behind an obstacle, it pushes against the obstacle where the policy would go round.
"""

from __future__ import annotations

import math

import numpy as np

from agents.observation import Observation
from agents.shield import SafetyShield, roll
from base.platform import OMEGA_MAX, Ramp, wrap_angle

#: m/s tried (the P3-DX backs at up to 0.2), backwards straight only: the lidar sees the front half,
#: and a robot backing while turning swung a rear corner into a cylinder it remembered wrong.
SPEEDS = (0.3, 0.2, 0.15, 0.1, 0.05, 0.0, -0.1)
TURNS = tuple(np.linspace(-OMEGA_MAX, OMEGA_MAX, 11))  # rad/s tried
HORIZON = 1.0  # s a command is rolled forward for, then braked to a stop
STEP = 0.1  # s between the poses checked
#: m kept from every return (which the shield already takes its lidar error nearer): the dense level's
#: narrowest gaps leave 5 cm a side, too little for the shield's 6 cm. At 1 cm a robot drove along a
#: cylinder 6 mm off, which the world counts as contact (it does below about 1 cm).
MARGIN = 0.02
#: m: returns this near the footprint at both sides of the way hand the wheel over, and it is handed
#: back after HOLD ticks with none this near. At 0.12 m a robot coming to the dense field fast was
#: vetoed (and turned away) further out, and looped outside it. Asking for the shield's veto as well
#: (the first version) left the actor in charge where it turned away from a gap unvetoed.
TIGHT = OPEN = 0.3
HOLD = 10
REACH = 1.0  # m: the waypoint is scored at most this far along its bearing
#: The score's weights: metres of headway toward the waypoint, the end heading's error (per pi rad),
#: and clearance up to ROOM m (so that a wide berth does not outweigh headway). Where clearance weighed
#: more than turning (3.0 up to 0.08 m, heading 0.4), a robot facing a cylinder chose to stand rather
#: than turn in place toward its route.
PROGRESS, HEADING, SPARE, ROOM = 2.0, 1.0, 1.5, 0.06
STUCK_TICKS = 3  # ticks with no command that moves, after which it backs off...
BACK_SPEED, BACK_TICKS = 0.15, 8  # ...this fast, this long (about 10 cm, with the ramp)
INSTANT = Ramp(math.inf, math.inf, math.inf)  # a robot whose velocities jump (the ideal world)


class Passage:
    """One robot's planner for gaps (it keeps state): `__call__(obs, shield, command)` after the
    shield has checked the policy's `command` this tick; returns the command to drive."""

    def __init__(self) -> None:
        self.hold = 0  # ticks left before the wheel goes back to the policy (0: the policy drives)
        self.stuck = 0  # ticks in a row without a command that moves
        self.back = 0  # ticks of backing off left
        self.ticks = 0  # ticks driven here, and back-offs begun (counts for tests and diagnosis)
        self.backoffs = 0

    def __call__(self, obs: Observation, shield: SafetyShield, command: tuple[float, float]) -> tuple[float, float]:
        px, py = shield.seen
        room = shield.footprint.clearance(px, py)
        near = float(room.min()) if px.size else math.inf
        if self.hold == 0:
            if not self.squeezed(px, py, room, obs.goal_angle):
                return command
            self.hold, self.back, self.stuck = HOLD, 0, 0
        elif near > OPEN:
            self.hold -= 1
            if self.hold == 0:
                shield.forget_escape()
                return command
        else:
            self.hold = HOLD
        self.ticks += 1
        return self.plan(obs, shield, px, py, min(MARGIN, near) - 1e-9)

    @staticmethod
    def squeezed(px: np.ndarray, py: np.ndarray, room: np.ndarray, bearing: float) -> bool:
        """Whether returns within `TIGHT` of the footprint lie at both sides of the line toward the
        waypoint (at `bearing`), ahead along it: a gap the way goes through, ahead or beside. (With
        something close at one side only the shield's own escapes do better: they turn the robot off
        a corner toward its target, tests/test_shield.py.) Taken along the heading instead, a robot
        driving past a gap beside it that its route turns into was turned away, and looped outside
        the dense field."""
        c, s = math.cos(bearing), math.sin(bearing)
        along, across = c * px + s * py, -s * px + c * py
        close = (room < TIGHT) & (along > 0.0)
        return bool(np.any(close & (across > 0.0)) and np.any(close & (across < 0.0)))

    def plan(
        self, obs: Observation, shield: SafetyShield, px: np.ndarray, py: np.ndarray, need: float
    ) -> tuple[float, float]:
        """The best command of the window, a back-off when none makes headway, or standing."""
        if self.back > 0:
            self.back -= 1
            if self.clearance(shield, px, py, -BACK_SPEED, 0.0) >= need:
                return -BACK_SPEED, 0.0
            self.back = 0
        reach = min(obs.goal_distance, REACH)
        wx, wy = reach * math.cos(obs.goal_angle), reach * math.sin(obs.goal_angle)
        best, best_score = (0.0, 0.0), -math.inf
        for v in SPEEDS:
            for w in TURNS if v >= 0.0 else (0.0,):  # back straight only: behind, it sees nothing
                x, y, th = self.roll(shield, v, w)
                room = shield.clearance_on(px, py, x, y, th, STEP * np.arange(1, x.size + 1))
                if room < need:
                    continue
                k = min(x.size, round(HORIZON / STEP)) - 1  # where the command, held, has taken it
                headway = reach - math.hypot(wx - x[k], wy - y[k])
                heading = abs(wrap_angle(math.atan2(wy - y[k], wx - x[k]) - th[k])) / math.pi
                score = PROGRESS * headway - HEADING * heading + SPARE * min(room, ROOM)
                if score > best_score:
                    best, best_score = (v, float(w)), score
        if abs(best[0]) < 0.02 and abs(best[1]) < 0.2:  # nothing that moves it on
            self.stuck += 1
            if self.stuck >= STUCK_TICKS:
                self.stuck, self.back = 0, BACK_TICKS
                self.backoffs += 1
            return 0.0, 0.0
        self.stuck = 0
        return best

    def roll(self, shield: SafetyShield, v: float, w: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The poses of the robot commanded (v, w) for `HORIZON`, then braked to a stop."""
        ramp = shield.ramp or INSTANT
        cv, cw = shield.now
        held = round(HORIZON / STEP)
        braking = 1 if ramp is INSTANT else math.ceil(max(abs(cv), abs(v)) / ramp.decel / STEP) + 1
        return roll(ramp, cv, cw, [STEP] * (held + braking), lambda i: (v, w) if i < held else (0.0, 0.0), held)

    def clearance(self, shield: SafetyShield, px: np.ndarray, py: np.ndarray, v: float, w: float) -> float:
        x, y, th = self.roll(shield, v, w)
        return shield.clearance_on(px, py, x, y, th, STEP * np.arange(1, x.size + 1))
