"""A finite radio in a real fleet: each agent acts only on what reached it, as the log shows."""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap.reader import make_reader

from base.runtime import free_port
from dream.config import FleetConfig
from dream.fleet import fly
from protocol.keys import Keys
from protocol.messages import AllocMessage, RadioLinks, decode
from protocol.radio import neighbours

RANGE_M = 3.0
SLACK_NS = 1_000_000_000  # a round spans some ticks: a member counts if in reach in the last 1 s of sim time


def rounds_out_of_reach(path: Path, keys: Keys) -> tuple[int, list[tuple[int, int, float]]]:
    """From a fleet's MCAP: how many allocation messages the agents sent, and (robot, member, sim s)
    for every member of a round that a robot took part in who was not in its reach (by the world's
    logged links) in the `SLACK_NS` before. A round's members are the robots whose contributions the
    agent waits for and computes its own from: what it acts on."""
    links: list[tuple[int, tuple[int, ...]]] = []
    rounds: list[tuple[int, AllocMessage]] = []
    with path.open("rb") as f:
        for _, _, record in make_reader(f).iter_messages(topics=[keys.radio, *(keys.alloc(str(k)) for k in range(3))]):
            msg = decode(record.data)
            if isinstance(msg, RadioLinks):
                links.append((record.log_time, msg.pairs))
            elif isinstance(msg, AllocMessage):
                rounds.append((record.log_time, msg))
    t0 = links[0][0]
    outside = []
    for t, msg in rounds:
        # the links in force at some time of the last second: the last told before it, and any since
        before = [pairs for s, pairs in links if s <= t - SLACK_NS][-1:]
        near = before + [pairs for s, pairs in links if t - SLACK_NS < s <= t]
        heard = set().union(*(neighbours(p, msg.robot) for p in near))
        outside += [(msg.robot, m, (t - t0) / 1e9) for m in msg.members if m != msg.robot and m not in heard]
    return len(rounds), outside


@pytest.mark.parametrize("control", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_every_round_an_agent_takes_part_in_is_among_robots_in_its_reach(tmp_path: Path, control: bool) -> None:
    """Seed 0's robots start more than 3 m apart and meet on their way: with a 3 m radio each plans
    alone at first, then with those it meets; the mission is still done, every goal once. The
    control (the agents' radio switched off: they hear everyone) plans with robots out of reach,
    and the check sees it."""
    cfg = FleetConfig.of(
        robots=3, seed=0, radio_range=RANGE_M, out=tmp_path / "run.mcap", endpoint=f"tcp/127.0.0.1:{free_port()}"
    )
    if control:
        cfg.role_args = {f"agent/{k}": ["--disable", "radio"] for k in range(3)}
    summary = fly(cfg, progress=False).to_dict()
    rounds, outside = rounds_out_of_reach(Path(summary["mcap"]), Keys(summary["run"]))
    assert rounds >= 3  # (each robot's own round at the start, at least)
    if control:
        assert outside, "with the radio off, rounds among robots out of reach"
        return
    assert outside == []
    assert summary["ended"] == "complete" and summary["collisions"] == 0 and not summary["stranded"]
    assert all(len(rs) == 1 for rs in summary["reached_by"].values()), summary["reached_by"]
    assert all(r["radio_dropped"] > 0 for r in summary["agent_reports"].values())
    assert 0 < summary["world"]["radio"]["connected_share"] < 1  # apart at the start, together at times
