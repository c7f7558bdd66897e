"""The allocation protocol alone: N processes, each a real Zenoh peer running `Consensus`, and nothing else.

`dream bench system --parts allocation` times the first round inside full fleets, where the world's
first tick, the logger and the agents' other traffic share the cores with it. This times the same
round (same layout, same method, same agent loop: messages in through a queue, `poll` out) with only
the members running, so that the two figures side by side say how much of a fleet's round is the
protocol itself and how much is the company it keeps.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import time

import numpy as np

from base.runtime import THREAD_VARS
from world.scenario import generate


def member(
    me: int, robots: int, arena: float, seed: int, method: str, endpoint: str, ready, go, start_at, results
) -> None:
    """One member: join, rehearse, wait for the common start, run the round, report its wall time."""
    from agents.allocation import Allocation
    from allocator.energy import energy_model
    from protocol.bus import Bus
    from protocol.keys import Keys
    from protocol.messages import AllocMessage
    from protocol.session import ZenohOptions, open_session

    spec = generate(robots, seed, arena=arena)
    listen = [endpoint] if me == 0 else ["tcp/127.0.0.1:0"]
    with open_session(ZenohOptions(listen=listen, connect=[] if me == 0 else [endpoint])) as session:
        bus = Bus(session, Keys(f"rounds-alone-{seed}"), f"agent/{me}")
        inbox: queue.Queue = queue.Queue()
        bus.subscribe(bus.keys.alloc("*"), AllocMessage, inbox.put)
        bus.declare(bus.keys.alloc(str(me)))
        allocation = Allocation(me, spec, method, energy_model("fitted", spec.arena))
        allocation.live = set(range(robots))
        start = spec.starts[me]
        state = (start.x, start.y, start.yaw, 1.0)
        ready.wait()
        go.wait()
        while time.monotonic() < start_at.value:
            time.sleep(0.0005)
        began = time.monotonic()
        until, reported = began + 10.0, False
        while time.monotonic() < until:
            out, agreed = allocation.poll(state)
            if out is not None:
                bus.publish(bus.keys.alloc(str(me)), out)
            if agreed is not None and not reported:
                rnd = allocation.rounds[0]
                results.put((me, rnd["agreed_ms"], rnd["assignment"]))
                reported, until = True, time.monotonic() + 1.0  # keep answering peers still settling
            try:  # the agent loop's wait while a round is under way
                allocation.on_message(inbox.get(timeout=0.005))
            except queue.Empty:
                pass
        if not reported:
            results.put((me, None, None))


def one_round(robots: int, arena: float, seed: int, method: str, endpoint: str) -> dict:
    """Every member's wall time from the common start to its agreed assignment."""
    # one BLAS/OpenMP thread per member, as `dream` gives its agents (spawned children read these at start)
    os.environ.update({var: "1" for var in THREAD_VARS})
    ctx = mp.get_context("spawn")
    ready, go, start_at, results = ctx.Barrier(robots + 1), ctx.Event(), ctx.Value("d", 0.0), ctx.Queue()
    procs = [
        ctx.Process(target=member, args=(k, robots, arena, seed, method, endpoint, ready, go, start_at, results))
        for k in range(robots)
    ]
    for p in procs:
        p.start()
    try:
        ready.wait(timeout=120)
        time.sleep(1.0)  # let every peer's declarations reach every other
        start_at.value = time.monotonic() + 0.2
        go.set()
        got = [results.get(timeout=60) for _ in procs]
    finally:
        for p in procs:
            p.join(timeout=10)
            if p.is_alive():
                p.kill()
    ms = [m for _, m, _ in got if m is not None]
    plans = {str(a) for _, m, a in got if m is not None}
    return {
        "p50": float(np.median(ms)) if ms else None,
        "p99": float(max(ms)) if ms else None,
        "n": len(ms),
        "agreed": len(plans) == 1 and len(ms) == robots,
    }
