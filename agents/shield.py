"""A safety shield between a navigation policy and the motors: it vetoes commands that would drive
the robot into what its lidar has seen.

A learned policy collides now and then (a few per cent of episodes in clutter or among other robots);
a robot's owner wants none. Each tick the shield predicts the footprint (`Footprint`: the P3-DX box
unless told another) over a short horizon under the policy's command, and passes the command when
the footprint keeps `margin` from every return, or at least does not come closer to any than it is
now (so that a robot already too close can drive along the wall it is near, or turn away).
Otherwise it takes the clear command nearest to the policy's, where losing speed weighs more than
changing the turn (a robot that swerves round an obstacle keeps going), and when that would mean
standing still it turns in place, so that the next tick shows the policy another scene instead of
the one it keeps answering the same way; it keeps turning that way for a while, and then until the
policy's own command is clear. The policy stays in charge wherever it is clear.

Two traps of a forward-only box are kept out of: something ahead inside the circle that its
corners sweep turning in place (it could then neither drive nor turn: `Footprint.clearance_to_turn`),
and what is beside or behind it when it turns. Where what is beside a corner blocks the turn
that the policy wants, the robot moves straight back or on a little and then turns that way
(`SafetyShield.room`) rather than away against the policy; in a pocket narrower than that circle,
its target behind it, it backs straight out until it can turn to it (`SafetyShield.cornered`).
The lidar sees the front half only, so the shield remembers the returns near the robot, moved by its
own motion (each observation's v and omega, held for one control tick, `dt`: the mission's), and
checks those that have gone out of view too.

A robot whose velocities ramp (the P3-DX's acceleration limits, `base.platform.Ramp`: 1.7 s and
0.42 m to stop from full speed) cannot stop at once: the shield then predicts the command as the
robot would follow it, from its speeds now, held over the horizon and braked to a stop after it, so
that a command passes only if the robot can still stop clear once it has obeyed it. A lidar that
errs (the realistic world's: ±15 mm systematic, 5 mm noise) may read a return further than it is:
the shield then takes every return `error` nearer (`base.platform.LIDAR_ERROR`); without that, a
robot wedged down to the last 5 mm turned its corner into a cylinder (the reckless driver of
tests/test_shield.py, 1 of 8 arenas).

Other robots move, and the lidar sees only the front half: the robots near that the observation
names (`Observation.peers`, from their own pose estimates) are kept clear of too, each as its
footprint where it will be over the same horizon. A robot with ramped velocities is taken to brake
from its speeds now (its own shield answers for the rest: each of two robots that can still stop
clear of where the other stops if it brakes keeps them apart when both do); a robot without ramps
can stop at once, and is taken to stand where it is. Two robots that met side by side at the edge
of each other's lidar (goal missions, 8 robots, seed 7, the realistic world) touched and stood in
contact for good without this. Their estimates err (`peer_error`: both robots' localization).

It works on the raw ranges, ray by ray, in the directions the scan itself names (`Observation`
keeps both); a reading that is not
finite or lies inside the robot is no obstacle (a broken ray: the agent stops on a lidar that is
mostly broken, `agents.observation.blind`). One shield per robot, called once per tick. Pure NumPy.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from agents.observation import BLIND_RANGE, Observation, Peer
from base.platform import DT, LIDAR_RANGE, OMEGA_MAX, ROBOT_LENGTH, ROBOT_WIDTH, V_MAX, Ramp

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
#: Ticks of turning in place, the policy's own command blocked all along, after which the robot is
#: boxed in (a corner inside the circle its own corners sweep: it turns one way, then back, for
#: good; exploring seed 0 in the realistic world, 450 s between a box's corner and the wall) ...
BOXED_TICKS = 40
#: ... and then backs up this fast for this many ticks, straight, if what it remembers behind it
#: leaves room: about 10 cm, with the ramp.
BACK_SPEED = 0.15
BACK_TICKS = 10
#: rad: a target further off the heading than this lies behind the robot. One with it so, in a
#: pocket narrower than the circle its corners sweep (the walls it sees and remembers beside it),
#: backs straight out, whatever the policy asks, until it can turn to it (`cornered`): there the
#: actor (forward only) stood asking to turn, and drove back in when a backup gave it room to
#: (tests/test_planner.py, a pocket 0.55 m wide).
BEHIND = math.pi / 2
#: A fallback slower than this (m/s) is standing, and turns in place instead: under a millimetre a
#: tick, less than the lidar's noise (`base.platform.LIDAR_SIGMA`, 5 mm), so the next scan shows the
#: policy the same scene. A policy slowing to a stop gets fallbacks of a fraction of its speed: one
#: of 0.0003 m/s, its turn blocked, left a robot standing about 400 ticks with the way open.
STANDSTILL = 0.01
BRAKE_STEP = 0.1  # s between the poses checked while a ramped robot brakes after the horizon
PEER_RANGE = 2.0  # m: robots further than this cannot reach this one within the horizon and braking


@dataclass(frozen=True)
class Footprint:
    """The robot's shape as the shield keeps it clear, in its own frame (x ahead, y to the left, centred
    where it turns): a box `length` × `width`, or a disc of `radius`. The policy sees only ranges and
    the goal, so behind a shield that knows another robot's shape it can drive that robot."""

    kind: Literal["box", "disc"] = "box"
    length: float = ROBOT_LENGTH  # m, a box's side along the heading (default: the P3-DX's)
    width: float = ROBOT_WIDTH  # m, a box's side across it
    radius: float = 0.0  # m, a disc's

    def __post_init__(self) -> None:
        sizes = (self.length, self.width) if self.kind == "box" else (self.radius,)
        if self.kind not in ("box", "disc") or not all(s > 0.0 for s in sizes):
            raise ValueError(f"not a footprint: {self}")

    @property
    def front(self) -> float:
        """How far ahead of the centre the footprint reaches (m): its front bumper."""
        return self.length / 2 if self.kind == "box" else self.radius

    @property
    def sweep(self) -> float:
        """The radius of the circle that the footprint sweeps turning in place (m)."""
        return math.hypot(self.length, self.width) / 2 if self.kind == "box" else self.radius

    def outline(self, spacing: float = 0.06) -> np.ndarray:
        """Points along the footprint's edge, at most `spacing` apart: (2, n)."""
        if self.kind == "disc":
            a = np.linspace(0.0, 2 * math.pi, math.ceil(2 * math.pi * self.radius / spacing), endpoint=False)
            return self.radius * np.vstack([np.cos(a), np.sin(a)])
        hx, hy = self.length / 2, self.width / 2
        corners = np.array([(hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy), (hx, hy)])
        points = []
        for a, b in zip(corners, corners[1:]):
            n = math.ceil(math.dist(a, b) / spacing)
            points.append(a + (b - a) * np.arange(n)[:, None] / n)
        return np.concatenate(points).T

    def clearance(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """Signed distance of points (in the robot's frame) from the footprint: negative inside."""
        if self.kind == "disc":
            return np.hypot(px, py) - self.radius
        dx = np.abs(px) - self.length / 2
        dy = np.abs(py) - self.width / 2
        outside = np.hypot(np.maximum(dx, 0.0), np.maximum(dy, 0.0))
        return np.where((dx > 0) | (dy > 0), outside, np.maximum(dx, dy))

    def clearance_to_turn(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """`clearance`, and for a point ahead of the front bumper also its distance outside the circle
        that the footprint sweeps turning in place, less `TURN_SLACK`, whichever is less.

        The robot drives forward only. Stopped with something in front inside that circle, it could
        neither drive nor turn without touching it: a trap. Keeping what is ahead outside the circle
        keeps the turn in place possible. Points beside the robot may come closer: it passes gaps
        little wider than itself, and drives on along a wall it is near. (A disc sweeps only itself.)
        """
        ahead = px > self.front
        turn = np.where(ahead, np.hypot(px, py) - self.sweep + TURN_SLACK, np.inf)
        return np.minimum(self.clearance(px, py), turn)


P3DX = Footprint()  # the platform's: the box the world's robots are


class SafetyShield:
    """`filter(obs, v, omega) -> (v, omega)`: the policy's command, or the nearest clear fallback."""

    def __init__(
        self,
        margin: float = 0.06,
        horizon: float = 0.3,
        substeps: int = 6,
        speeds: tuple[float, ...] = (1.0, 0.5, 0.25, 0.0),
        dt: float = DT,
        ramp: Ramp | None = None,
        error: float = 0.0,
        peer_error: float = 0.0,
        footprint: Footprint = P3DX,
    ) -> None:
        """`ramp`: the robot's acceleration limits (None: its velocities jump to the command);
        `error`: how much further than it is the lidar may read a return (m); `peer_error`: how far
        another robot may be from where the two robots' estimates put it (m); `footprint`: the
        robot's shape, and that of the robots near (a fleet of one kind)."""
        # margin and horizon: 6 cm kept free over 0.3 s, chosen on the validation arenas (clutter,
        # alone and four robots); two robots closing head-on at full speed cover 0.1 m a tick
        self.margin = margin  # m of free space the footprint keeps from every return
        self.horizon = horizon  # s the command is assumed to be held for
        self.times = np.linspace(horizon / substeps, horizon, substeps)
        self.speeds = speeds  # fractions of the commanded speed tried, in order
        self.dt = dt  # s a command is held for: the mission's tick
        self.ramp = ramp
        self.error = error
        self.peer_error = peer_error
        self.footprint = footprint
        self._outline = footprint.outline()
        #: the robots near this tick, each with its poses over the longest horizon a command may need
        self._peers: list[tuple[Peer, tuple[np.ndarray, np.ndarray, np.ndarray]]] = []
        self._now = (0.0, 0.0)  # the robot's velocities this tick (the observation's)
        self._memory = np.empty((2, 0))  # x, y of remembered returns, in this tick's frame
        #: this tick's returns and the remembered ones out of view, as the last `filter` checked them
        self.seen: tuple[np.ndarray, np.ndarray] = (np.empty(0), np.empty(0))
        self._escape: tuple[float, float, int] | None = None  # the escape under way (v, omega), its ticks left
        self._then = 0.0  # the turn rate that the escape's straight move makes room for (0: none)
        self._boxed = 0  # ticks in a row the policy's command was blocked and the robot turned in place
        self.backups = 0  # times it backed out of a place where it could not turn
        self.vetoes = 0  # commands changed so far

    @property
    def now(self) -> tuple[float, float]:
        """The robot's velocities this tick (the last observation's)."""
        return self._now

    def returns(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        """The lidar returns (x ahead, y to the left, m) in the robot's frame, each `error` nearer than
        it reads; nothing seen: none."""
        angles = obs.ray_angles()
        r = obs.ranges
        assert r is not None  # (ray_angles needs them)
        seen = np.isfinite(r) & (r >= BLIND_RANGE) & (r < LIDAR_RANGE - 1e-6)
        near = r[seen] - self.error
        return near * np.cos(angles[seen]), near * np.sin(angles[seen])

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

    def poses(self, v: float, omega: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The robot's poses (x, y, heading, in this tick's frame) over the horizon, commanded (v,
        omega), and their times: on arcs at once, or ramped from its speeds now and then braked to a
        stop."""
        if self.ramp is None:
            theta = omega * self.times
            if abs(omega) > 1e-9:
                return v / omega * np.sin(theta), v / omega * (1.0 - np.cos(theta)), theta, self.times
            return v * self.times, np.zeros_like(theta), theta, self.times
        (cv, cw), n = self._now, self.times.size
        steps = self.steps(v)
        x, y, th = roll(self.ramp, cv, cw, steps, lambda i: (v, omega) if i < n else (0.0, 0.0), stop_after=n)
        return x, y, th, np.cumsum(steps[: x.size])

    def steps(self, v: float) -> list[float]:
        """The time steps of a ramped prediction commanded speed `v`: the horizon's, then braking ones,
        enough to stop from the faster of `v` and the speed now (a prediction ends at its standstill)."""
        assert self.ramp is not None
        braking = math.ceil(max(abs(self._now[0]), abs(v)) / self.ramp.decel / BRAKE_STEP) + 1
        return [float(self.times[0])] * self.times.size + [BRAKE_STEP] * braking

    def peer_poses(self, peer: Peer, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where `peer` will be at `times` (this robot's frame): braking from its speeds now, or standing."""
        if self.ramp is None:
            return np.full(times.size, peer.x), np.full(times.size, peer.y), np.full(times.size, peer.yaw)
        x, y, th = roll(self.ramp, peer.v, peer.omega, list(np.diff(times, prepend=0.0)), lambda i: (0.0, 0.0))
        c, s = math.cos(peer.yaw), math.sin(peer.yaw)
        return peer.x + c * x - s * y, peer.y + s * x + c * y, peer.yaw + th

    def clearance(self, px: np.ndarray, py: np.ndarray, v: float, omega: float) -> float:
        """The least clearance of the returns (px, py), and of the robots near, from the footprint over
        the horizon, driving (v, omega)."""
        if px.size == 0 and not self._peers:
            return math.inf
        return self.clearance_on(px, py, *self.poses(v, omega))

    def clearance_on(
        self, px: np.ndarray, py: np.ndarray, x: np.ndarray, y: np.ndarray, theta: np.ndarray, times: np.ndarray
    ) -> float:
        """The least clearance of the returns (px, py), and of the robots near, from the footprint at
        the poses (x, y, theta) it takes at `times` (this tick's frame); a robot near is taken to
        stand where it stops once its predicted poses run out."""
        c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
        dx, dy = px[None, :] - x[:, None], py[None, :] - y[:, None]
        shape, (lx, ly) = self.footprint, self._outline
        least = float(shape.clearance_to_turn(c * dx + s * dy, -s * dx + c * dy).min()) if px.size else math.inf
        for _, path in self._peers:
            qx, qy, qth = (np.pad(a[: times.size], (0, max(0, times.size - a.size)), mode="edge") for a in path)
            qc, qs = np.cos(qth)[:, None], np.sin(qth)[:, None]
            ox = qx[:, None] + qc * lx - qs * ly - x[:, None]
            oy = qy[:, None] + qs * lx + qc * ly - y[:, None]
            least = min(least, float(shape.clearance(c * ox + s * oy, -s * ox + c * oy).min()) - self.peer_error)
        return least

    def peer_clearance(self) -> float:
        """The least clearance of the robots near from the footprint now."""
        least, (lx, ly) = math.inf, self._outline
        for p, _ in self._peers:
            c, s = math.cos(p.yaw), math.sin(p.yaw)
            ox, oy = p.x + c * lx - s * ly, p.y + s * lx + c * ly
            least = min(least, float(self.footprint.clearance(ox, oy).min()) - self.peer_error)
        return least

    def filter(self, obs: Observation, v: float, omega: float) -> tuple[float, float]:
        self._now = (obs.v, obs.omega)
        # every command's times are a prefix of these
        near = [p for p in obs.peers if math.hypot(p.x, p.y) < PEER_RANGE]
        longest = self.times if self.ramp is None or not near else np.cumsum(self.steps(max(V_MAX, abs(v))))
        self._peers = [(p, self.peer_poses(p, longest)) for p in near]
        px, py = self.seen = self.remember(obs, *self.returns(obs))
        if px.size == 0 and not self._peers:
            return v, omega
        clear = self.footprint.clearance_to_turn(px, py)
        need = min(self.margin, float(clear.min()) if clear.size else math.inf, self.peer_clearance()) - 1e-9
        toward = math.copysign(OMEGA_MAX, obs.goal_angle)
        if abs(obs.goal_angle) > BEHIND and self.cornered(px, py, toward):
            # a straight move, then the turn to the target (`_then`): the policy, driving on, would
            # take it back in
            self._escape, self._then, self._boxed = (-BACK_SPEED, 0.0, 0), toward, 0
            self.vetoes += 1
            return -BACK_SPEED, 0.0
        if self._escape is not None:
            ev, w, left = self._escape
            blocked = ev == 0.0 and self.clearance(px, py, v, omega) < need  # a straight move lasts its ticks only
            if self.clearance(px, py, ev, w) >= TURN_FLOOR and (left > 0 or blocked):
                self._escape = (ev, w, left - 1)
                self.vetoes += 1
                return self.boxed_in(px, py) or (ev, w)
            self._escape, then, self._then = None, self._then, 0.0
            if then and self.clearance(px, py, v, omega) < need and self.clearance(px, py, 0.0, then) >= TURN_FLOOR:
                self._escape = (0.0, then, 0)  # made room for the policy's turn: turn so while it is blocked
                self.vetoes += 1
                return self.boxed_in(px, py) or (0.0, then)
        if self.clearance(px, py, v, omega) >= need:
            self._boxed = 0
            return v, omega
        self.vetoes += 1
        best, best_cost = (0.0, 0.0), math.inf
        for k in self.speeds:
            for w in (omega, *OMEGAS):
                cost = SPEED_WEIGHT * (1.0 - k) * v / V_MAX + abs(w - omega) / OMEGA_MAX
                if cost < best_cost and self.clearance(px, py, v * k, w) >= need:
                    best, best_cost = (v * k, w), cost
        if abs(best[0]) < STANDSTILL and (v > 0.0 or best[1] == 0.0):
            # Stopped while the policy wants to move: it would ask again for the same blocked move.
            # Turn in place instead, away from the nearest return first, so that the next tick shows
            # it another scene. A turn may eat into the margin, never into the last half of it (a
            # robot wedged so that neither way keeps that: down to TURN_FLOOR): it is checked
            # again every tick, and over the horizon it is three ticks' worth. It goes on
            # for ESCAPE_TICKS, then while the policy's command stays blocked: a policy that wants
            # the blocked way round would otherwise win back what the turn gained, for good. A
            # policy that turns is turned its own way first, and where that is blocked, moved
            # straight to where it is not (`room`): turned the other way, it turns back, for good.
            away = OMEGA_MAX if clear.size and py[int(np.argmin(clear))] < 0.0 else -OMEGA_MAX
            if omega != 0.0:
                away = math.copysign(OMEGA_MAX, omega)
                move = self.room(px, py, away, need / 2) if self.clearance(px, py, 0.0, away) < need / 2 else None
                if move is not None:
                    self._escape, self._then = (move, 0.0, BACK_TICKS - 1), away
                    return move, 0.0
            for least in (need / 2, TURN_FLOOR):
                for w in (away, -away):
                    if self.clearance(px, py, 0.0, w) >= least:
                        self._escape = (0.0, w, ESCAPE_TICKS - 1)
                        return self.boxed_in(px, py) or (0.0, w)
        return best

    def room(self, px: np.ndarray, py: np.ndarray, omega: float, least: float) -> float | None:
        """The speed of a straight move (forward or back at `BACK_SPEED`, for `BACK_TICKS`) that keeps
        `least` from the returns, and from whose end a turn in place `omega`'s way, as far as an escape
        turns, keeps `TURN_FLOOR`: of the two, the one that leaves the turn more room; None: neither.

        Something beside a front corner blocks the turn to that side; the escape turned away from it
        while the policy, its target that side, turned back, for good (a robot with a cylinder at its
        front-left corner and its target to the left was wedged so 60 s exploring; a scene like it
        in tests/test_shield.py). A little way back or on, the corner clears it. (The robots near
        are checked tick by tick as the move goes, as in every escape.)"""
        if px.size == 0:
            return None
        shift = BACK_SPEED * BACK_TICKS * self.dt  # m: what the move covers (ramped: with its braking)
        best, most = None, TURN_FLOOR
        for speed in (BACK_SPEED, -BACK_SPEED):
            d = math.copysign(shift, speed)
            along = self.footprint.clearance_to_turn(px[None, :] - d * np.linspace(0.25, 1.0, 4)[:, None], py)
            turned = self.turn_clearance(px, py, omega, d)
            if along.min() >= least and turned >= most:
                best, most = speed, turned
        return best

    def turn_clearance(self, px: np.ndarray, py: np.ndarray, omega: float, shift: float = 0.0) -> float:
        """The least clearance of the returns from the footprint turning in place `omega`'s way as far
        as an escape turns (`ESCAPE_TICKS` at full rate), from `shift` m straight ahead."""
        turn = np.linspace(0.0, math.copysign(ESCAPE_TICKS * OMEGA_MAX * self.dt, omega), 9)[:, None]
        c, s = np.cos(turn), np.sin(turn)
        qx = px[None, :] - shift
        return float(self.footprint.clearance_to_turn(c * qx + s * py, -s * qx + c * py).min())

    def cornered(self, px: np.ndarray, py: np.ndarray, toward: float) -> bool:
        """Whether the robot is in a pocket it cannot turn round in, with the way back open: the
        returns beside it (along its length) nearest at its left and at its right closer together
        than the circle its corners sweep is wide, the turn `toward`'s way (as far as an escape
        turns) not keeping `TURN_FLOOR`, and straight back at `BACK_SPEED` keeping it. (A wall at
        one side only blocks the turns too, but backing along it would not free them.)"""
        beside = np.abs(px) <= self.footprint.front
        left, right = py[beside & (py > 0.0)], py[beside & (py < 0.0)]
        if left.size == 0 or right.size == 0 or left.min() - right.max() >= 2 * self.footprint.sweep:
            return False
        if self.turn_clearance(px, py, toward) >= TURN_FLOOR:
            return False
        return self.clearance(px, py, -BACK_SPEED, 0.0) >= TURN_FLOOR

    def forget_escape(self) -> None:
        """Drop the escape under way: another controller drove meanwhile (`agents.passage`)."""
        self._escape, self._then, self._boxed = None, 0.0, 0

    def boxed_in(self, px: np.ndarray, py: np.ndarray) -> tuple[float, float] | None:
        """Called on every tick of a turn in place: after `BOXED_TICKS` of them in a row, a backup
        (straight back for `BACK_TICKS`, if the returns remembered behind leave `TURN_FLOOR`), or
        None to go on turning."""
        self._boxed += 1
        if self._boxed < BOXED_TICKS or self.clearance(px, py, -BACK_SPEED, 0.0) < TURN_FLOOR:
            return None
        self._boxed = 0
        self.backups += 1
        self._escape = (-BACK_SPEED, 0.0, BACK_TICKS - 1)
        return -BACK_SPEED, 0.0


def roll(
    ramp: Ramp,
    v: float,
    omega: float,
    steps: list[float],
    target: Callable[[int], tuple[float, float]],
    stop_after: int | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The poses (from the origin) of a robot at speeds (v, omega) that ramps toward `target(i)` over
    each of `steps` (s); with `stop_after`, done at the first standstill from that step on."""
    xs, ys, ths, x, y, th = [], [], [], 0.0, 0.0, 0.0
    for i, step in enumerate(steps):
        nv, nw = ramp.step(v, omega, *target(i), step)
        mid = th + (omega + nw) / 4 * step
        x, y = x + (v + nv) / 2 * step * math.cos(mid), y + (v + nv) / 2 * step * math.sin(mid)
        th += (omega + nw) / 2 * step
        v, omega = nv, nw
        xs.append(x)
        ys.append(y)
        ths.append(th)
        if stop_after is not None and i >= stop_after and v == 0.0 and omega == 0.0:
            break
    return np.array(xs), np.array(ys), np.array(ths)
