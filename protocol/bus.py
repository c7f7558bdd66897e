"""Typed publish/subscribe over one Zenoh session, with the bookkeeping every process needs.

The bus stamps each outgoing message with the sender, its incarnation (this process's start) and a
per-incarnation sequence number, counts what it publishes (the run summary checks that the log holds
exactly that many), decodes what arrives, checks it against the key it came on
(`protocol.identity`), and counts and logs what it rejects instead of raising into Zenoh's threads.
An agent's bus may be tuned to a finite radio (`tune_radio`): it then hears only the robots in reach.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Callable
from typing import overload

import zenoh

from protocol.identity import decode_from, speaker
from protocol.keys import Keys
from protocol.messages import DecodeError, M, Message, ProcessReport, RadioLinks, decode, encode
from protocol.radio import Radio

log = logging.getLogger(__name__)


@overload
def decode_key_blind(key: str, data: bytes, expected: None = None) -> Message: ...
@overload
def decode_key_blind(key: str, data: bytes, expected: type[M]) -> M: ...
def decode_key_blind(key: str, data: bytes, expected: type[Message] | None = None) -> Message:
    """`decode` alone: the payload is believed, whatever key it came on."""
    return decode(data, expected)


class Bus:
    def __init__(
        self, session: zenoh.Session, keys: Keys, sender: str, *, block_all: bool = False, trust_payload: bool = False
    ) -> None:
        """`block_all` makes best-effort streams (scans, odometry, clock) block instead of drop:
        lockstep runs use it so that nothing is lost and a replay is exact. `trust_payload` believes
        whoever a message says it is from: only for a fault scenario's negative control."""
        self.session = session
        self.keys = keys
        self.sender = sender
        self.incarnation = time.time_ns()  # a restart of `sender` is told apart from the process before it
        self.block_all = block_all
        self._decode = decode_key_blind if trust_payload else decode_from
        self.published = 0
        self.rejected = 0
        # Two locks: a publisher may block in `put` (congestion control BLOCK) while Zenoh's threads
        # wait to deliver; they must never wait on that one to count a reject (a deadlock under garbage).
        self._publish_lock = threading.Lock()
        self._reject_lock = threading.Lock()
        self._reach_lock = threading.Lock()  # orders agents' liveliness with the radio's links
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._handles: list[object] = []  # subscribers, tokens: kept alive until close
        self.radio: Radio | None = None  # a finite radio (`tune_radio`); None: every robot is heard
        self._agents_up: set[int] = set()  # agents whose liveliness token is there, heard or not
        self._agent_watchers: list[Callable[[int, bool], None]] = []

    # ------------------------------------------------------------ publishing
    def declare(self, key: str, *, reliable: bool = True) -> None:
        """Declare the publisher for `key` ahead of the first message. A publisher that has just been
        declared does not know its remote subscribers yet: what it puts in its first few tens of
        milliseconds can reach none of them. Processes declare theirs before they join."""
        with self._publish_lock:
            self._publisher(key, reliable)

    def _publisher(self, key: str, reliable: bool) -> zenoh.Publisher:
        pub = self._publishers.get(key)
        if pub is None:
            block = reliable or self.block_all
            pub = self.session.declare_publisher(
                key,
                express=True,
                congestion_control=zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP,
            )
            self._publishers[key] = pub
        return pub

    def publish(self, key: str, msg: Message, *, reliable: bool = True) -> Message:
        """Put `msg` on `key`. Reliable messages block when congested; others may be dropped."""
        with self._publish_lock:
            pub = self._publisher(key, reliable)
            msg = dataclasses.replace(msg, sender=self.sender, incarnation=self.incarnation, seq=self.published)
            self.published += 1
            pub.put(encode(msg))
        return msg

    def report(self, role: str, index: int, extra: str = "") -> None:
        """The last message of a process: how many it published, this one included."""
        self.publish(
            self.keys.report(role, index),
            ProcessReport(role=role, index=index, published=self.published + 1, rejected=self.rejected, extra=extra),
        )

    # ------------------------------------------------------------ receiving
    def subscribe(self, key: str, msg_type: type[M], callback: Callable[[M], None]) -> None:
        """Call `callback` with each valid `msg_type` message on `key` that speaks for whom its key
        says; count and log the rest, and whatever the callback raises on one.

        The callback runs on a Zenoh thread: it must be quick and must not call Zenoh.
        """

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            try:
                msg = self._decode(key, sample.payload.to_bytes(), msg_type)
                if self.radio is not None and not self._in_reach(key):
                    self.radio.drop()
                    return
                callback(msg)
            except DecodeError as err:
                self.reject(key, err)
            except Exception as err:  # a message we could not handle: never into Zenoh's thread
                self.reject(key, RuntimeError(f"handling it failed: {type(err).__name__}: {err}"))

        self._handles.append(self.session.declare_subscriber(key, on_sample))

    def reject(self, key: str, err: Exception) -> None:
        with self._reject_lock:
            self.rejected += 1
            n = self.rejected
        if n <= 10 or n % 1000 == 0:  # a flood of garbage must not flood the log as well
            log.warning("%s rejected message #%d on %s: %s", self.sender, n, key, err)

    # ------------------------------------------------------------ the radio
    def tune_radio(self, robot: int, mesh: bool = False) -> None:
        """From now on hear only what robot `robot`'s radio reaches (with `mesh`, hop by hop), as the
        world's `RadioLinks` say: messages from agents out of reach are dropped (and counted), and
        those agents look gone."""
        self.radio = Radio(robot, mesh)
        self.subscribe(self.keys.radio, RadioLinks, self._on_links)

    def _in_reach(self, key: str) -> bool:
        """Whether a message on `key` reaches this bus: the world's always; an agent's, when in reach."""
        assert self.radio is not None
        sender = (speaker(key) or ("",))[0]
        return not sender.startswith("agent/") or self.radio.hears(int(sender.removeprefix("agent/")))

    def _on_links(self, links: RadioLinks) -> None:
        assert self.radio is not None
        with self._reach_lock:
            changed = self.radio.update(links)
            if changed is None:
                return
            came, went = changed
            for k in sorted((came | went) & self._agents_up - {self.radio.robot}):
                for watcher in self._agent_watchers:
                    watcher(k, k in came)

    def in_reach(self) -> frozenset[int] | None:
        """The robots this bus hears now (every one without a radio: None then), itself included;
        None too while a tuned radio has heard no links yet."""
        if self.radio is None or not self.radio.known:
            return None
        return self.radio.reach()

    # ------------------------------------------------------------ liveliness
    def declare_alive(self, role: str, index: int = 0) -> None:
        """Hold a liveliness token for this process until the bus closes (or the process dies)."""
        self._handles.append(self.session.liveliness().declare_token(self.keys.alive(role, index)))

    def watch_alive(self, role: str, callback: Callable[[int, bool], None]) -> None:
        """Call `callback(index, alive)` as processes of `role` appear and vanish (past ones included).
        A token of another shape (`alive/agent/x`) is counted as rejected and ignored."""

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            try:
                _, k = Keys.parse_alive(key)
            except ValueError as err:
                self.reject(key, err)
                return
            alive = sample.kind == zenoh.SampleKind.PUT
            if role != "agent":
                callback(k, alive)
                return
            with self._reach_lock:
                (self._agents_up.add if alive else self._agents_up.discard)(k)
                if self.radio is None or self.radio.hears(k):  # else it comes alive here in reach
                    callback(k, alive)

        if role == "agent":
            with self._reach_lock:
                self._agent_watchers.append(callback)

        self._handles.append(
            self.session.liveliness().declare_subscriber(self.keys.alive_all(role), on_sample, history=True)
        )

    def serve(self, key: str, handler: Callable[[zenoh.Query], None]) -> None:
        """Answer queries on `key` (a queryable, undeclared on close)."""
        self._handles.append(self.session.declare_queryable(key, handler))

    def listen(self, key: str, callback: Callable[[zenoh.Sample], None]) -> None:
        """Every raw sample on `key`, undecoded (the logger's subscription; undeclared on close)."""
        self._handles.append(self.session.declare_subscriber(key, callback))

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare everything this bus declared, whatever happened before (a `with` block calls it)."""
        for handle in reversed(self._handles):
            undeclare = getattr(handle, "undeclare", None)
            if undeclare:
                undeclare()
        self._handles.clear()
        for pub in self._publishers.values():
            pub.undeclare()
        self._publishers.clear()
