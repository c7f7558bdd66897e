"""Where a process's CPU goes: per named stage of its loop (this thread's CPU time), and per thread.

A stage is timed with `time.thread_time` (CPU of the calling thread, not wall time: on a loaded
machine the wall clock also counts the other processes' turns). The threads' totals come from
/proc (Linux), by thread name, so that the Zenoh runtime's threads, which decode and deliver every
message, show beside the main loop.
"""

from __future__ import annotations

import os
import time
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager


class StageClock:
    """CPU milliseconds per stage, summed over the loop's turns (`tick` counts them)."""

    def __init__(self) -> None:
        self.ms: dict[str, float] = defaultdict(float)
        self.ticks = 0

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        t = time.thread_time()
        try:
            yield
        finally:
            self.ms[name] += (time.thread_time() - t) * 1e3

    def tick(self) -> None:
        self.ticks += 1

    def per_tick(self) -> dict[str, float]:
        """Mean CPU ms per turn of each stage."""
        return {name: round(ms / max(1, self.ticks), 4) for name, ms in sorted(self.ms.items())}


def thread_cpu_s() -> dict[str, float]:
    """CPU seconds (user + system) of this process's threads, summed by thread name ({} off Linux); the
    Python threads besides the main one are named as the process is (threading names no native thread)."""
    out: dict[str, float] = defaultdict(float)
    hz = os.sysconf("SC_CLK_TCK")
    try:
        tasks = os.listdir("/proc/self/task")
    except OSError:
        return {}
    for tid in tasks:
        try:
            with open(f"/proc/self/task/{tid}/stat") as f:
                stat = f.read()
        except OSError:  # the thread has ended
            continue
        # the main thread's name is the process's (its command line, once `setproctitle` has set it)
        name = "main" if int(tid) == os.getpid() else stat[stat.index("(") + 1 : stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2 :].split()
        out[name] += (int(fields[11]) + int(fields[12])) / hz  # utime, stime: fields 14 and 15 of stat
    return {name: round(s, 3) for name, s in sorted(out.items())}
