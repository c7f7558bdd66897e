"""Where a process's CPU goes (`base.cpu`): CPU time, not wall time, per stage and per thread."""

from __future__ import annotations

import threading
import time

from base.cpu import StageClock, thread_cpu_s


def spin(seconds: float) -> None:
    end = time.thread_time() + seconds
    while time.thread_time() < end:
        pass


def test_a_stage_counts_the_cpu_it_spends_and_not_the_time_it_waits() -> None:
    clock = StageClock()
    for _ in range(4):
        clock.tick()
        with clock.stage("busy"):
            spin(0.02)
        with clock.stage("asleep"):
            time.sleep(0.02)
    per_tick = clock.per_tick()
    assert 18 <= per_tick["busy"] <= 40, per_tick
    assert per_tick["asleep"] < 2, per_tick


def test_each_thread_is_counted_under_its_name() -> None:
    spin(0.05)
    threads = thread_cpu_s()
    assert threads["main"] >= 0.04, threads
    seen: dict[str, float] = {}

    def work() -> None:
        spin(0.2)
        seen.update(thread_cpu_s())

    worker = threading.Thread(target=work)
    worker.start()
    worker.join()
    assert sum(seen.values()) - seen["main"] >= 0.15, seen  # the worker's own (counted in 10 ms ticks)
