"""A rogue process for the `garbage` scenario: bad payloads on every key of a run.

First, with `--poison HEX`, that one payload `--poison-per-key` times on every key; then `--count`
payloads of these kinds, in turn: random bytes, valid messages cut short, oversized payloads, a valid
message with another schema version, a valid message of the wrong type for the key, msgpack that is
not a map, maps with a missing, an unknown or an out-of-range field, well-formed messages broken
field by field (`dream.faults.mutants`: wrong types, unhashables, nesting, huge and empty values),
and a well-formed task state from a sender that may speak on no key (`protocol.identity`).
Everything is published reliably, so that every subscriber receives every payload and its reject
count can be checked exactly. Prints what it sent per key as JSON on stdout.

    python -m dream.faults.rogue --run RUN --robots 3 --count 10000 --connect tcp/127.0.0.1:7447
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator

import msgpack
import numpy as np
import zenoh

from dream.faults.mutants import mixed
from protocol.keys import Keys
from protocol.messages import (
    MAX_PAYLOAD_BYTES,
    SCHEMA_VERSION,
    TYPE_KEY,
    VERSION_KEY,
    AllocMessage,
    BatteryState,
    ClockTick,
    DecodeError,
    LidarScan,
    Odometry,
    TaskState,
    VelocityCommand,
    decode,
    encode,
)
from protocol.session import add_arguments, open_session, options_from_args

ROBOT_TOPICS = ("scan", "odom", "pose", "cmd_vel", "battery", "task", "status", "map")


OVERSIZED_EVERY = 10  # rounds of payloads per oversized one: 64 KiB each, they are kept to about 1 %
MUTANTS_PER_ROUND = 4
#: what the mutants are made from: a message of each kind a robot's keys carry
MUTATED = (
    LidarScan(robot=0, ranges=(1.0,) * 8),
    Odometry(robot=0),
    VelocityCommand(robot=0),
    BatteryState(robot=0),
    TaskState(robot=0, goals_reached=(1,)),
    AllocMessage(robot=0, members=(0, 1)),
)


def invalid_mutants(rng: np.random.Generator) -> Iterator[bytes]:
    """Mutants that no receiver may accept, whatever its key: some changes leave a message valid
    (an int where a float goes), and a valid payload would not be counted as rejected."""
    for _, data in mixed(MUTATED, rng):
        try:
            decode(data)
        except DecodeError:
            yield data


def payloads(rng: np.random.Generator, oversized: bool, mutants: Iterator[bytes]) -> list[bytes]:
    """One of each kind of bad payload (fresh random parts each call)."""
    valid = encode(Odometry(robot=0, tick=1, x=1.0, y=2.0))
    body = msgpack.unpackb(encode(TaskState(robot=0, phase="to_goal")))
    big = [b"\x00" * (MAX_PAYLOAD_BYTES + 1)] if oversized else []  # oversized
    return (
        big
        + [
            rng.bytes(int(rng.integers(1, 300))),  # noise
            valid[: int(rng.integers(1, len(valid)))],  # truncated
            msgpack.packb({**msgpack.unpackb(valid), VERSION_KEY: SCHEMA_VERSION + 7}),  # wrong version
            encode(ClockTick(tick=3)),  # wrong type on any robot key
            msgpack.packb([1, 2, 3]),  # not a map
            msgpack.packb({k: v for k, v in body.items() if k != "phase"}),  # missing field
            msgpack.packb({**body, "extra": 1}),  # unknown field
            msgpack.packb({**body, "robot": -5}),  # out of range
            msgpack.packb({**body, TYPE_KEY: "alloc", "parts": "x"}),  # type confusion
            msgpack.packb({**msgpack.unpackb(encode(AllocMessage(robot=1))), "members": [10**9]}),  # alloc, bad member
            *(next(mutants) for _ in range(MUTANTS_PER_ROUND)),  # broken field by field
            encode(TaskState(sender="agent/999", robot=0, phase="to_goal")),  # well-formed, a false speaker
        ]
    )


def keys_of(keys: Keys, robots: int) -> list[str]:
    """Every data key of a run with `robots` robots."""
    out = [keys.robot(k, t) for k in range(robots) for t in ROBOT_TOPICS]
    out += [keys.alloc(str(k)) for k in range(robots)]
    out += [keys.clock, keys.report("agent", 0)]
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", required=True)
    parser.add_argument("--robots", type=int, required=True)
    parser.add_argument("--count", type=int, default=10_000, help="payloads in all, spread over every key")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--poison",
        type=bytes.fromhex,
        default=None,
        metavar="HEX",
        help="one payload to send --poison-per-key times on every key first",
    )
    parser.add_argument("--poison-per-key", type=int, default=1000)
    add_arguments(parser)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    run_keys = Keys(args.run)
    keys = keys_of(run_keys, args.robots)
    sent: Counter[str] = Counter()
    with open_session(options_from_args(args)) as session:
        # Publish only once this session has met every process (their liveliness tokens) and the
        # routes to their subscribers are in place: what is sent before would reach only some.
        seen: set[str] = set()
        met = threading.Event()

        def on_token(sample: zenoh.Sample) -> None:
            seen.add(str(sample.key_expr))
            if len(seen) >= args.robots + 1:
                met.set()

        token_sub = session.liveliness().declare_subscriber(run_keys.alive_all("*"), on_token, history=True)
        pubs = {k: session.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK) for k in keys}
        if not met.wait(30):
            print(f"rogue: met only {sorted(seen)}", file=sys.stderr)
        time.sleep(1.0)
        token_sub.undeclare()
        if args.poison is not None:
            for _ in range(args.poison_per_key):
                for key in keys:
                    pubs[key].put(args.poison)
                    sent[key] += 1
        kinds: list[bytes] = []
        rounds = 0
        mutants = invalid_mutants(rng)
        for i in range(args.count):
            if not kinds:
                kinds = payloads(rng, oversized=rounds % OVERSIZED_EVERY == 0, mutants=mutants)
                rounds += 1
            key = keys[i % len(keys)]
            pubs[key].put(kinds.pop())
            sent[key] += 1
        time.sleep(2.0)  # let the queues drain: closing the session drops what is still queued
        for pub in pubs.values():
            pub.undeclare()
    json.dump(dict(sent), sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
