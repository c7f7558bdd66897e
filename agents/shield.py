"""A safety shield between a navigation policy and the motors: it vetoes commands that would drive
the robot into what its lidar has seen.

A learned policy collides now and then (a few per cent of episodes in clutter or among other robots);
a robot's owner wants none. Each tick the shield predicts the footprint (the P3-DX box) over a short
horizon under the policy's command, and passes the command when the footprint keeps `margin` from
every return, or at least does not come closer to any than it is now (so that a robot already too
close can drive along the wall it is near, or turn away). Otherwise it takes the clear command
nearest to the policy's, where losing speed weighs more than changing the turn (a robot that
swerves round an obstacle keeps going), and when that would mean standing still it turns in place,
so that the next tick shows the policy another scene instead of the one it keeps answering the
same way; it keeps turning that way for a while, and then until the policy's own command is clear.
The policy stays in charge wherever it is clear.

Two traps of a forward-only box are kept out of: something ahead inside the circle that its
corners sweep turning in place (it could then neither drive nor turn: `clearance_to_turn`), and
what is beside or behind it when it turns. The lidar sees the front half only, so the shield
remembers the returns near the robot, moved by its own motion (each observation's v and omega,
held for one control tick, `dt`: the mission's), and checks those that have gone out of view too.

It works on the raw ranges, ray by ray, in the directions the scan itself names (`Observation`
keeps both); a reading that is not
finite or lies inside the robot is no obstacle (a broken ray: the agent stops on a lidar that is
mostly broken, `agents.observation.blind`). One shield per robot, called once per tick. Pure NumPy.
"""

from __future__ import annotations

import math

import numpy as np

from agents.observation import BLIND_RANGE, Observation
from base.platform import DT, LIDAR_RANGE, OMEGA_MAX, ROBOT_LENGTH, ROBOT_RADIUS, ROBOT_WIDTH, V_MAX

OMEGAS = tuple(np.linspace(-OMEGA_MAX, OMEGA_MAX, 9))  # turn rates tried when the policy's is not clear
#: How much more losing speed weighs than changing the turn rate, in choosing a fallback: a robot
#: that swerves round an obstacle keeps going, a robot that stops in front of it asks again.
SPEED_WEIGHT = 3.0
#: What ahead of the robot may come this much closer than the margin to its turning circle: with the
#: 6 cm margin, 2 cm outside the circle, so that a gap 0.5 m wide is still taken head-on.
TURN_SLACK = 0.04
#: A turn in place, once begun, lasts this many ticks (1.6 rad at full rate) unless it gets blocked:
#: a robot with a wall behind it that wants to turn round the blocked way then comes round the other.
ESCAPE_TICKS = 16
MEMORY_RANGE = 1.0  # m: returns further from the robot than this are forgotten
#: A robot that can turn neither way within half its margin may turn in place down to this clearance
#: (m) rather than stand for good, and a turn in place once begun goes on down to it: two robots met
#: in a passage 1.2 m wide (exploring, 3 robots, seed 0) each had the other's corner a centimetre
#: outside the circle its own corners sweep, and stood for 450 s.
TURN_FLOOR = 0.005


def box_clearance(px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Signed distance of points (in the robot's frame) from its footprint: negative inside."""
    dx = np.abs(px) - ROBOT_LENGTH / 2
    dy = np.abs(py) - ROBOT_WIDTH / 2
    outside = np.hypot(np.maximum(dx, 0.0), np.maximum(dy, 0.0))
    return np.where((dx > 0) | (dy > 0), outside, np.maximum(dx, dy))


def clearance_to_turn(px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """`box_clearance`, and for a point ahead of the front bumper also its distance outside the circle
    that the corners sweep turning in place, less `TURN_SLACK`, whichever is less.

    The robot drives forward only. Stopped with something in front inside that circle, it could
    neither drive nor turn without touching it: a trap. Keeping what is ahead outside the circle
    keeps the turn in place possible. Points beside the robot may come closer: it passes gaps
    little wider than itself, and drives on along a wall it is near.
    """
    ahead = px > ROBOT_LENGTH / 2
    turn = np.where(ahead, np.hypot(px, py) - ROBOT_RADIUS + TURN_SLACK, np.inf)
    return np.minimum(box_clearance(px, py), turn)


class SafetyShield:
    """`filter(obs, v, omega) -> (v, omega)`: the policy's command, or the nearest clear fallback."""

    def __init__(
        self,
        margin: float = 0.06,
        horizon: float = 0.3,
        substeps: int = 6,
        speeds: tuple[float, ...] = (1.0, 0.5, 0.25, 0.0),
        dt: float = DT,
    ) -> None:
        # margin and horizon: 6 cm kept free over 0.3 s, chosen on the validation arenas (clutter,
        # alone and four robots); two robots closing head-on at full speed cover 0.1 m a tick
        self.margin = margin  # m of free space the footprint keeps from every return
        self.horizon = horizon  # s the command is assumed to be held for
        self.times = np.linspace(horizon / substeps, horizon, substeps)
        self.speeds = speeds  # fractions of the commanded speed tried, in order
        self.dt = dt  # s a command is held for: the mission's tick
        self._memory = np.empty((2, 0))  # x, y of remembered returns, in this tick's frame
        self._escape: tuple[float, int] | None = None  # the turn in place under way, and its ticks left
        self.vetoes = 0  # commands changed so far

    @staticmethod
    def returns(obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        """The lidar returns (x ahead, y to the left, m) in the robot's frame; nothing seen: none."""
        angles = obs.ray_angles()
        r = obs.ranges
        assert r is not None  # (ray_angles needs them)
        seen = np.isfinite(r) & (r >= BLIND_RANGE) & (r < LIDAR_RANGE - 1e-6)
        return r[seen] * np.cos(angles[seen]), r[seen] * np.sin(angles[seen])

    def remember(self, obs: Observation, px: np.ndarray, py: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """This tick's returns and the remembered ones now out of view (behind the robot's centre).

        Moves the memory by the last tick's motion, forgets what is far or back in view (the scan
        covers it again: a robot that has driven off leaves no ghost in front), and stores the near
        returns of this tick."""
        mx, my = self._memory
        if mx.size:
            dtheta = obs.omega * self.dt
            dx, dy = obs.v * self.dt * math.cos(dtheta / 2), obs.v * self.dt * math.sin(dtheta / 2)
            c, s = math.cos(dtheta), math.sin(dtheta)
            mx, my = c * (mx - dx) + s * (my - dy), -s * (mx - dx) + c * (my - dy)
            keep = (mx < 0.0) & (np.hypot(mx, my) < MEMORY_RANGE)
            mx, my = mx[keep], my[keep]
        near = np.hypot(px, py) < MEMORY_RANGE
        self._memory = np.vstack([np.r_[mx, px[near]], np.r_[my, py[near]]])
        return np.r_[px, mx], np.r_[py, my]

    def clearance(self, px: np.ndarray, py: np.ndarray, v: float, omega: float) -> float:
        """The least clearance of the returns (px, py) from the footprint over the horizon, driving (v, omega)."""
        if px.size == 0:
            return math.inf
        t = self.times
        theta = omega * t
        if abs(omega) > 1e-9:
            x = v / omega * np.sin(theta)
            y = v / omega * (1.0 - np.cos(theta))
        else:
            x, y = v * t, np.zeros_like(t)
        c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
        dx, dy = px[None, :] - x[:, None], py[None, :] - y[:, None]
        return float(clearance_to_turn(c * dx + s * dy, -s * dx + c * dy).min())

    def filter(self, obs: Observation, v: float, omega: float) -> tuple[float, float]:
        px, py = self.remember(obs, *self.returns(obs))
        if px.size == 0:
            return v, omega
        clear = clearance_to_turn(px, py)
        need = min(self.margin, float(clear.min())) - 1e-9
        if self._escape is not None:
            w, left = self._escape
            if self.clearance(px, py, 0.0, w) >= TURN_FLOOR and (left > 0 or self.clearance(px, py, v, omega) < need):
                self._escape = (w, left - 1)
                self.vetoes += 1
                return 0.0, w
            self._escape = None
        if self.clearance(px, py, v, omega) >= need:
            return v, omega
        self.vetoes += 1
        best, best_cost = (0.0, 0.0), math.inf
        for k in self.speeds:
            for w in (omega, *OMEGAS):
                cost = SPEED_WEIGHT * (1.0 - k) * v / V_MAX + abs(w - omega) / OMEGA_MAX
                if cost < best_cost and self.clearance(px, py, v * k, w) >= need:
                    best, best_cost = (v * k, w), cost
        if best[0] == 0.0 and (v > 0.0 or best[1] == 0.0):
            # Stopped while the policy wants to move: it would ask again for the same blocked move.
            # Turn in place instead, away from the nearest return first, so that the next tick shows
            # it another scene. A turn may eat into the margin, never into the last half of it (a
            # robot wedged so that neither way keeps that: down to TURN_FLOOR): it is checked
            # again every tick, and over the horizon it is three ticks' worth. It goes on
            # for ESCAPE_TICKS, then while the policy's command stays blocked: a policy that wants
            # the blocked way round would otherwise win back what the turn gained, for good.
            away = OMEGA_MAX if py[int(np.argmin(clear))] < 0.0 else -OMEGA_MAX
            for least in (need / 2, TURN_FLOOR):
                for w in (away, -away):
                    if self.clearance(px, py, 0.0, w) >= least:
                        self._escape = (w, ESCAPE_TICKS - 1)
                        return 0.0, w
        return best
