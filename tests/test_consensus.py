"""Decentralized allocation: the rounds' logic, then real agent processes settling a plan over Zenoh."""

from __future__ import annotations

import json
import signal
import threading
import time

import numpy as np
import pytest

from agents.allocation import Allocation
from allocator.consensus import MAX_ATTEMPTS, Consensus, Mission, Problem, View, f32, make_method
from allocator.energy import fitted_model, paper_model
from allocator.methods import make_allocator
from allocator.problem import Costs
from conftest import spawn
from protocol.bus import Bus
from protocol.keys import Keys
from protocol.messages import ProcessReport, TaskState, encode
from protocol.session import open_session
from world.scenario import generate


def mission_of(robots: int, seed: int, model=None) -> tuple[Mission, dict[int, tuple[float, ...]]]:
    """A fleet layout as `Mission`, and each robot's state at its start (random charge by seed)."""
    spec = generate(robots, seed)
    rng = np.random.default_rng(seed)
    mission = Mission(np.array([[g.x, g.y] for g in spec.goals]), np.array([[h.x, h.y] for h in spec.homes]),
                      model or fitted_model(), spec.arena)
    states = {k: f32([s.x, s.y, s.yaw, rng.uniform(0.15, 1.0)]) for k, s in enumerate(spec.starts)}
    return mission, states


def settle(peers: dict[int, Consensus], view: View, states, drop: float = 0.0, seed: int = 0,
           limit: int = 20_000) -> None:
    """Run the rounds with every message delivered to every other peer (or lost with probability `drop`)."""
    rng = np.random.default_rng(seed)
    now = 0.0
    for k, c in peers.items():
        c.start(view, states[k], now)
    for _ in range(limit):
        now += 0.01
        for k, c in peers.items():
            msg = c.poll(now)
            if msg is None:
                continue
            for other, d in peers.items():
                if other != k and rng.random() >= drop:
                    d.receive(msg, now)
        if all(c.agreed is not None for c in peers.values()):
            return
    raise AssertionError("the rounds did not settle")


@pytest.mark.parametrize("method", ["gnn", "auction", "optimal", "greedy", "random"])
def test_every_member_agrees_on_the_plan_the_method_makes(method: str) -> None:
    """Five robots, messages lost at random: all agree, on exactly the plan the method makes in one process."""
    for seed in range(3):
        mission, states = mission_of(5, seed)
        view = View(tuple(range(5)), tuple(range(5)))
        peers = {k: Consensus(k, make_method(method), mission) for k in range(5)}
        settle(peers, view, states, drop=0.3, seed=seed)
        agreed = [c.agreed for c in peers.values()]
        assert all(a == agreed[0] for a in agreed)
        goals = [g for g, _ in agreed[0].values() if g is not None]
        docks = [d for _, d in agreed[0].values()]
        assert len(set(goals)) == len(goals) == 5 and len(set(docks)) == 5
        if method != "random":
            problem = Problem.build(view, states, mission)
            assert agreed[0] == problem.assignment(make_allocator(method).allocate(problem.instance, mission.model))


@pytest.mark.parametrize("method", ["gnn", "auction", "optimal"])
def test_a_rehearsal_runs_the_method_to_a_decision_and_leaves_nothing_behind(method: str) -> None:
    """The warm-up before the mission: every stage of the method runs (for each member, until one
    decides); no round is left open, nothing is sent, and the real round agrees as without it."""
    mission, states = mission_of(5, 1)
    real = make_method(method)
    stages: list[int] = []

    class Counted:
        def step(self, stage, *args):
            out = real.step(stage, *args)
            stages.append(-stage if isinstance(out, dict) else stage)
            return out

    rehearsed = Consensus(0, Counted(), mission)
    rehearsed.rehearse(states)
    assert stages and stages[-1] < 0 and set(range(1, -stages[-1])) <= set(stages)
    assert rehearsed.round is None and rehearsed.poll(0.0) is None and rehearsed.agreed is None
    view = View(tuple(range(5)), tuple(range(5)))
    plain = {k: Consensus(k, make_method(method), mission) for k in range(5)}
    settle(plain, view, states)
    peers = {0: rehearsed, **{k: Consensus(k, make_method(method), mission) for k in range(1, 5)}}
    settle(peers, view, states)
    assert all(c.agreed == plain[0].agreed for c in peers.values())


def test_a_robot_that_cannot_afford_any_goal_is_parked_at_the_nearest_dock() -> None:
    mission, states = mission_of(3, 0)
    states[1] = f32([*states[1][:3], 0.1])        # below what any journey needs with the margin
    view = View((0, 1, 2), (0, 1, 2))
    problem = Problem.build(view, states, mission)
    assert problem.robots == (0, 2) and problem.parked == {1: 1}   # its own dock is where it stands
    peers = {k: Consensus(k, make_method("gnn"), mission) for k in range(3)}
    settle(peers, view, states)
    plan = peers[0].agreed
    assert plan[1] == (None, 1) and {plan[0][0], plan[2][0]} < {0, 1, 2}
    costs = Costs.of(problem.instance, mission.model)
    assert not costs.stranded(make_allocator("gnn").allocate(problem.instance, mission.model)).any()


def test_members_that_disagree_retry_and_then_take_the_lowest_members_plan() -> None:
    """Robot 2 plans with another energy model (a misconfigured agent): the plans differ, the round is
    retried, and after the last attempt everyone takes robot 0's plan rather than acting on two."""
    mission, states = mission_of(3, 4)
    other = Mission(mission.goals, mission.docks, paper_model(), mission.arena)
    view = View((0, 1, 2), (0, 1, 2))
    ours, theirs = Problem.build(view, states, mission), Problem.build(view, states, other)
    robot0 = ours.assignment(make_allocator("greedy").allocate(ours.instance, mission.model))
    assert robot0 != theirs.assignment(make_allocator("greedy").allocate(theirs.instance, other.model))
    peers = {k: Consensus(k, make_method("greedy"), other if k == 2 else mission) for k in range(3)}
    settle(peers, view, states)
    assert all(c.round.attempt == MAX_ATTEMPTS - 1 for c in peers.values())
    assert all(c.agreed == robot0 for c in peers.values())


def test_a_silent_member_is_reported_missing_after_the_timeout() -> None:
    mission, states = mission_of(3, 1)
    view = View((0, 1, 2), (0, 1, 2))
    peers = {k: Consensus(k, make_method("gnn"), mission, timeout=0.5) for k in (0, 1)}  # robot 2 never speaks
    for k, c in peers.items():
        c.start(view, states[k], 0.0)
    for now in np.arange(0.01, 0.45, 0.01):
        for k, c in peers.items():
            if (msg := c.poll(now)) is not None:
                peers[1 - k].receive(msg, now)
        assert not c.missing(now)
    assert peers[0].missing(0.6) == {2} and peers[0].agreed is None


def test_the_first_step_waits_until_every_robot_of_the_plan_follows_it() -> None:
    """An agent that has agreed holds its first tick until its peers' task states show that they
    follow the plan too: until then a peer may still be settling the round."""
    spec = generate(3, 2)
    allocations = {k: Allocation(k, spec, "greedy", fitted_model()) for k in range(3)}
    for a in allocations.values():
        a.live = {0, 1, 2}
    for _ in range(100):
        for k, a in allocations.items():
            start = spec.starts[k]
            msg, _ = a.poll((start.x, start.y, start.yaw, 1.0))
            for other in (allocations[j] for j in allocations if j != k and msg is not None):
                other.on_message(msg)
        if all(a.plan is not None for a in allocations.values()):
            break
    first = allocations[0]
    assert first.plan is not None and not first.team_follows
    first.on_task(TaskState(robot=1, phase="to_goal"))
    first.on_task(TaskState(robot=2, phase="waiting"))   # robot 2 has not agreed yet
    assert not first.team_follows
    first.on_task(TaskState(robot=2, phase="to_home"))
    assert first.team_follows


def test_five_agent_processes_settle_an_assignment_over_zenoh(tmp_path, hub, endpoint) -> None:
    """Five real `dream agent` processes, no world and no allocator: the test only answers the mission
    query, as the world would. They settle one assignment among themselves and report it."""
    keys = Keys("consensus-test")
    spec = generate(5, 2)
    reports: dict[int, ProcessReport] = {}
    done = threading.Event()

    def on_report(msg: ProcessReport) -> None:
        reports[msg.index] = msg
        if len(reports) == 5:
            done.set()

    with open_session(hub) as session:
        bus = Bus(session, keys, "test")
        queryable = session.declare_queryable(keys.mission, lambda q: q.reply(keys.mission, encode(spec)))
        bus.subscribe(keys.reports, ProcessReport, on_report)
        agents = [spawn("agent", "--id", str(k), "--run", keys.run, "--connect", endpoint, "--soc", "0.9",
                        "--battery-model", "spm") for k in range(5)]
        try:
            rounds_seen = threading.Event()
            seen: set[int] = set()

            def on_alloc(sample) -> None:
                seen.add(int(str(sample.key_expr).rsplit("/", 1)[1]))
                if len(seen) == 5:
                    rounds_seen.set()
            sub = session.declare_subscriber(keys.alloc("*"), on_alloc)
            assert rounds_seen.wait(120), f"allocation messages only from {sorted(seen)}"
            time.sleep(2.0)   # let the round finish
            for a in agents:
                a.send_signal(signal.SIGINT)
            assert done.wait(30), f"reports from {sorted(reports)} only"
            sub.undeclare()
        finally:
            for a in agents:
                a.wait(30)
            queryable.undeclare()
    rounds = {k: json.loads(r.extra)["allocation"] for k, r in reports.items()}
    assert all(len(rs) == 1 for rs in rounds.values()), rounds
    plans = {json.dumps(rs[0]["assignment"], sort_keys=True) for rs in rounds.values()}
    assert len(plans) == 1
    plan = json.loads(plans.pop())
    assert sorted(g for g, _ in plan.values()) == list(range(5)) and sorted(d for _, d in plan.values()) == list(range(5))
    assert all(rs[0]["members"] == [0, 1, 2, 3, 4] for rs in rounds.values())


def test_the_benchmark_round_alone_agrees_across_real_processes(endpoint) -> None:
    """`dream bench system`'s round without a fleet: three member processes, real Zenoh peers, agree."""
    from benchmarks.rounds_alone import one_round

    result = one_round(3, 10.0, 0, "greedy", endpoint)
    assert result["agreed"] and result["n"] == 3 and 0 < result["p50"] <= result["p99"]
