"""A finite radio: a robot hears only the robots within `radio_range` metres of it.

Real fleets have no global radio: Wi-Fi and mesh links reach tens of metres indoors, less through
walls. The medium is simulated in two halves. The world, which knows where every robot truly is,
publishes who reaches whom (`RadioLinks` on `world/radio`, from `links_within`) each time that
changes and every second. Each agent's `Bus` holds a `Radio` fed by those links and drops, before
any of the agent's callbacks sees it, every message from a robot out of reach, and reports a peer out
of reach as gone (its liveliness). The bus is the one way an agent's logic reaches the network, so
none of it can hear past the radio; the logger and `dream run` have no radio and see everything.

One hop by default: nothing is relayed. With a mesh (`radio_mesh`) the radios forward packets hop by
hop, as a mesh network (802.11s, BATMAN) does below the protocol, so a robot hears every robot its
links reach through others: its connected group. Either way a robot out of everyone's reach plans
and explores on what it knows; groups out of reach of each other plan apart, and meet again as one
group when they come in reach.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence

import numpy as np

from protocol.messages import RadioLinks


def links_within(x: Sequence[float], y: Sequence[float], range_m: float) -> tuple[int, ...]:
    """The pairs (i < j, flattened as `RadioLinks.pairs`) of robots at most `range_m` apart."""
    xy = np.column_stack([x, y])
    d = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
    i, j = np.nonzero(np.triu(d <= range_m, k=1))
    return tuple(int(v) for v in np.column_stack([i, j]).ravel())


def neighbours(pairs: Sequence[int], robot: int) -> frozenset[int]:
    """The robots that `pairs` links `robot` with."""
    a, b = pairs[0::2], pairs[1::2]
    return frozenset(q for p, q in zip(a, b) if p == robot) | frozenset(p for p, q in zip(a, b) if q == robot)


def group(pairs: Sequence[int], robot: int) -> frozenset[int]:
    """`robot` and every robot that `pairs` links it with, hop by hop."""
    reached, frontier = {robot}, [robot]
    while frontier:
        new = neighbours(pairs, frontier.pop()) - reached
        reached |= new
        frontier += new
    return frozenset(reached)


def connected(pairs: Sequence[int], robots: int) -> bool:
    """Whether robots 0..robots-1 would be one group if messages went hop by hop over `pairs`."""
    return len(group(pairs, 0)) >= robots


class Radio:
    """Whom robot `robot` hears: itself always, its peers as the world's latest links say (nobody
    before the first links arrive): those it links with, or with `mesh` its whole connected group.
    Thread-safe: links and messages come on Zenoh's threads."""

    def __init__(self, robot: int, mesh: bool = False) -> None:
        self.robot = robot
        self.mesh = mesh
        self.known = False  # links heard at least once
        self.dropped = 0  # messages from robots out of reach, never handed on
        self._reach: frozenset[int] = frozenset({robot})
        self._tick = -1
        self._lock = threading.Lock()

    def update(self, links: RadioLinks) -> tuple[frozenset[int], frozenset[int]] | None:
        """Take the world's links (older ones than the last are ignored): the robots come in reach and
        those gone out of it, or None if nothing changed for this robot."""
        with self._lock:
            if links.tick < self._tick:
                return None
            self._tick, self.known = links.tick, True
            now = group(links.pairs, self.robot) if self.mesh else neighbours(links.pairs, self.robot) | {self.robot}
            came, went = now - self._reach, self._reach - now
            self._reach = now
        return (came, went) if came or went else None

    def hears(self, robot: int) -> bool:
        return robot in self._reach

    def reach(self) -> frozenset[int]:
        """The robots this one hears now, itself included."""
        return self._reach

    def drop(self) -> None:
        with self._lock:
            self.dropped += 1
