"""The recovery behaviour: the fallback drives only after the primary has stalled, and for a while."""

from __future__ import annotations

from agents.observation import Observation
from agents.recovery import Recovering

RANGES = [5.0] * 180


def at(d: float, v: float = 0.0) -> Observation:
    return Observation.from_raw(RANGES, d, 0.5, v, 0.0)


def test_the_fallback_drives_after_a_stall_and_hands_back() -> None:
    calls = []

    def dither(obs: Observation) -> tuple[float, float]:  # caught in a limit cycle: left and right in place
        calls.append(obs.goal_distance)
        return 0.0, 1.0 if len(calls) % 2 else -1.0

    act = Recovering(dither, lambda *_: (0.3, 0.0), stall_ticks=10, handover_ticks=5)
    out = [act(at(3.0)) for _ in range(20)]
    assert [v for v, _ in out] == [0.0] * 10 + [0.3] * 5 + [0.0] * 5
    assert act.handovers == 1 and len(calls) == 20  # the primary is asked every tick


def test_progress_or_a_new_target_keeps_the_primary_driving() -> None:
    act = Recovering(lambda *_: (0.5, 0.0), lambda *_: (0.0, 0.0), stall_ticks=10, handover_ticks=5)
    distances = [5.0 - 0.05 * k for k in range(60)]  # 0.5 m/s: 0.05 m a tick
    distances += [8.0] * 9 + [7.5 - 0.05 * k for k in range(30)]  # a new, further target, then on
    assert all(act(at(d, 0.5)) == (0.5, 0.0) for d in distances)
    assert act.handovers == 0
