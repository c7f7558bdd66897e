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

import numpy as np

from agents.observation import BLIND_RANGE, Observation, Peer
from base.platform import DT, LIDAR_RANGE, OMEGA_MAX, ROBOT_LENGTH, ROBOT_RADIUS, ROBOT_WIDTH, V_MAX, Ramp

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
BRAKE_STEP = 0.1  # s between the poses checked while a ramped robot brakes after the horizon
PEER_RANGE = 2.0  # m: robots further than this cannot reach this one within the horizon and braking


def outline(spacing: float = 0.06) -> np.ndarray:
    """Points along the footprint's edge, at most `spacing` apart, in the robot's frame: (2, n)."""
    hx, hy = ROBOT_LENGTH / 2, ROBOT_WIDTH / 2
    corners = np.array([(hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy), (hx, hy)])
    points = []
    for a, b in zip(corners, corners[1:]):
        n = math.ceil(math.dist(a, b) / spacing)
        points.append(a + (b - a) * np.arange(n)[:, None] / n)
    return np.concatenate(points).T


OUTLINE = outline()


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
        ramp: Ramp | None = None,
        error: float = 0.0,
        peer_error: float = 0.0,
    ) -> None:
        """`ramp`: the robot's acceleration limits (None: its velocities jump to the command);
        `error`: how much further than it is the lidar may read a return (m); `peer_error`: how far
        another robot may be from where the two robots' estimates put it (m)."""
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
        #: the robots near this tick, each with its poses over the longest horizon a command may need
        self._peers: list[tuple[Peer, tuple[np.ndarray, np.ndarray, np.ndarray]]] = []
        self._now = (0.0, 0.0)  # the robot's velocities this tick (the observation's)
        self._memory = np.empty((2, 0))  # x, y of remembered returns, in this tick's frame
        self._escape: tuple[float, float, int] | None = None  # the escape under way (v, omega), its ticks left
        self._boxed = 0  # ticks in a row the policy's command was blocked and the robot turned in place
        self.backups = 0  # times it backed out of a place where it could not turn
        self.vetoes = 0  # commands changed so far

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
        x, y, theta, times = self.poses(v, omega)
        c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
        dx, dy = px[None, :] - x[:, None], py[None, :] - y[:, None]
        least = float(clearance_to_turn(c * dx + s * dy, -s * dx + c * dy).min()) if px.size else math.inf
        for _, path in self._peers:
            qx, qy, qth = (a[: times.size] for a in path)
            qc, qs = np.cos(qth)[:, None], np.sin(qth)[:, None]
            ox = qx[:, None] + qc * OUTLINE[0] - qs * OUTLINE[1] - x[:, None]
            oy = qy[:, None] + qs * OUTLINE[0] + qc * OUTLINE[1] - y[:, None]
            least = min(least, float(box_clearance(c * ox + s * oy, -s * ox + c * oy).min()) - self.peer_error)
        return least

    def peer_clearance(self) -> float:
        """The least clearance of the robots near from the footprint now."""
        least = math.inf
        for p, _ in self._peers:
            c, s = math.cos(p.yaw), math.sin(p.yaw)
            ox, oy = p.x + c * OUTLINE[0] - s * OUTLINE[1], p.y + s * OUTLINE[0] + c * OUTLINE[1]
            least = min(least, float(box_clearance(ox, oy).min()) - self.peer_error)
        return least

    def filter(self, obs: Observation, v: float, omega: float) -> tuple[float, float]:
        self._now = (obs.v, obs.omega)
        # every command's times are a prefix of these
        near = [p for p in obs.peers if math.hypot(p.x, p.y) < PEER_RANGE]
        longest = self.times if self.ramp is None or not near else np.cumsum(self.steps(max(V_MAX, abs(v))))
        self._peers = [(p, self.peer_poses(p, longest)) for p in near]
        px, py = self.remember(obs, *self.returns(obs))
        if px.size == 0 and not self._peers:
            return v, omega
        clear = clearance_to_turn(px, py)
        need = min(self.margin, float(clear.min()) if clear.size else math.inf, self.peer_clearance()) - 1e-9
        if self._escape is not None:
            ev, w, left = self._escape
            blocked = ev == 0.0 and self.clearance(px, py, v, omega) < need  # a backup lasts its ticks only
            if self.clearance(px, py, ev, w) >= TURN_FLOOR and (left > 0 or blocked):
                self._escape = (ev, w, left - 1)
                self.vetoes += 1
                return self.boxed_in(px, py) or (ev, w)
            self._escape = None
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
        if best[0] == 0.0 and (v > 0.0 or best[1] == 0.0):
            # Stopped while the policy wants to move: it would ask again for the same blocked move.
            # Turn in place instead, away from the nearest return first, so that the next tick shows
            # it another scene. A turn may eat into the margin, never into the last half of it (a
            # robot wedged so that neither way keeps that: down to TURN_FLOOR): it is checked
            # again every tick, and over the horizon it is three ticks' worth. It goes on
            # for ESCAPE_TICKS, then while the policy's command stays blocked: a policy that wants
            # the blocked way round would otherwise win back what the turn gained, for good.
            away = OMEGA_MAX if clear.size and py[int(np.argmin(clear))] < 0.0 else -OMEGA_MAX
            for least in (need / 2, TURN_FLOOR):
                for w in (away, -away):
                    if self.clearance(px, py, 0.0, w) >= least:
                        self._escape = (0.0, w, ESCAPE_TICKS - 1)
                        return self.boxed_in(px, py) or (0.0, w)
        return best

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
