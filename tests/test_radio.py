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
from protocol.radio import group, neighbours

RANGE_M = 3.0


HEARD_LAG_NS = 1_000_000_000  # sim ns (the log's time) within which an agent may not yet have heard a change of links


def rounds_out_of_reach(path: Path, keys: Keys, mesh: bool = False) -> tuple[int, list[tuple[int, int, float]]]:
    """From a fleet's MCAP: how many allocation rounds the agents took part in, and (robot, member,
    sim s) for every member of a robot's round who was never in its reach (by the world's logged
    links) while the robot sent that round's messages. A round's members are the robots whose
    contributions the agent waits for and computes its own from: what it acts on. (A round begun in
    reach is resent until it is agreed or the member is left out, after the member went out of reach.)
    With `mesh`, reach is hop by hop."""
    links: list[tuple[int, tuple[int, ...]]] = []
    spans: dict[tuple[int, str, int], tuple[int, int, AllocMessage]] = {}  # (robot, view, attempt) -> first, last
    with path.open("rb") as f:
        for _, _, record in make_reader(f).iter_messages(topics=[keys.radio, *(keys.alloc(str(k)) for k in range(3))]):
            msg = decode(record.data)
            if isinstance(msg, RadioLinks):
                links.append((record.log_time, msg.pairs))
            elif isinstance(msg, AllocMessage):
                first, _, _ = spans.get((msg.robot, msg.view, msg.attempt), (record.log_time, 0, msg))
                spans[(msg.robot, msg.view, msg.attempt)] = (first, record.log_time, msg)
    t0 = links[0][0]
    outside = []
    for first, last, msg in spans.values():
        # the links in force at some time of the round, or shortly before it: an agent acts on the links
        # it has heard, and a change reaches it some time after the logger (CI, a loaded machine: robots
        # 1 and 2 began a round 18.7 s in, each still holding the other in reach)
        begun = first - HEARD_LAG_NS
        during = [pairs for s, pairs in links if s <= begun][-1:] + [pairs for s, pairs in links if begun < s <= last]
        heard = set().union(*((group if mesh else neighbours)(p, msg.robot) for p in during))
        outside += [(msg.robot, m, (first - t0) / 1e9) for m in msg.members if m != msg.robot and m not in heard]
    return len(spans), outside


@pytest.mark.parametrize(
    "variant", ["hop", pytest.param("mesh", marks=pytest.mark.slow), pytest.param("control", marks=pytest.mark.slow)]
)
def test_every_round_an_agent_takes_part_in_is_among_robots_in_its_reach(tmp_path: Path, variant: str) -> None:
    """Seed 0's robots start more than 3 m apart and meet on their way: with a 3 m radio each plans
    alone at first, then with those it meets; the mission is still done (a goal may be reached twice:
    robots that plan apart may pick the same one, and one out of reach never hears the other's claim). The
    control (the agents' radio switched off: they hear everyone) plans with robots out of reach,
    and the check sees it. With a mesh, reach is hop by hop."""
    control = variant == "control"
    cfg = FleetConfig.of(
        robots=3,
        seed=0,
        radio_range=RANGE_M,
        radio_mesh=variant == "mesh",
        out=tmp_path / "run.mcap",
        endpoint=f"tcp/127.0.0.1:{free_port()}",
    )
    if control:
        cfg.role_args = {f"agent/{k}": ["--disable", "radio"] for k in range(3)}
    summary = fly(cfg, progress=False).to_dict()
    rounds, outside = rounds_out_of_reach(Path(summary["mcap"]), Keys(summary["run"]), mesh=variant == "mesh")
    assert rounds >= 3  # (each robot's own round at the start, at least)
    if control:
        assert outside, "with the radio off, rounds among robots out of reach"
        return
    assert outside == []
    assert summary["ended"] == "complete" and summary["collisions"] == 0 and not summary["stranded"]
    assert len(summary["reached_by"]) == summary["goals_total"]
    assert all(r["radio_dropped"] > 0 for r in summary["agent_reports"].values())
    assert 0 < summary["world"]["radio"]["connected_share"] < 1  # apart at the start, together at times
