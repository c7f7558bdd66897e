"""Decentralized allocation: the rounds' logic, then real agent processes settling a plan over Zenoh."""

from __future__ import annotations

import dataclasses
import json
import logging
import signal
import threading
import time

import numpy as np
import pytest
from conftest import spawn

from agents.allocation import WAKE_SETTLE_S, Allocation, Liveness
from agents.tasks import TaskFollower
from allocator.consensus import MAX_ATTEMPTS, Assignment, Consensus, Mission, Problem, View, f32, make_method
from allocator.energy import fitted_model, paper_model
from allocator.methods import make_allocator
from allocator.problem import Costs
from protocol.bus import Bus
from protocol.keys import Keys
from protocol.messages import AllocMessage, GoalBeacon, MissionSpec, Pose2D, ProcessReport, TaskState, encode
from protocol.session import open_session
from world.core import World
from world.process import REPEAT_S, WorldNode
from world.scenario import generate


def mission_of(robots: int, seed: int, model=None) -> tuple[Mission, dict[int, tuple[float, ...]]]:
    """A fleet layout as `Mission`, and each robot's state at its start (random charge by seed)."""
    spec = generate(robots, seed)
    rng = np.random.default_rng(seed)
    mission = Mission(
        np.array([[g.x, g.y] for g in spec.goals]),
        np.array([[h.x, h.y] for h in spec.homes]),
        model or fitted_model(),
        spec.arena,
    )
    states = {k: f32([s.x, s.y, s.yaw, rng.uniform(0.15, 1.0)]) for k, s in enumerate(spec.starts)}
    return mission, states


def settle(
    peers: dict[int, Consensus], view: View, states, drop: float = 0.0, seed: int = 0, limit: int = 20_000
) -> None:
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


@pytest.mark.parametrize("method", ["gnn", "auction", "optimal", "greedy", "random", "hungarian"])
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
    states[1] = f32([*states[1][:3], 0.1])  # below what any journey needs with the margin
    view = View((0, 1, 2), (0, 1, 2))
    problem = Problem.build(view, states, mission)
    assert problem.robots == (0, 2) and problem.parked == {1: 1}  # its own dock is where it stands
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
        assert not c.missing(now) and c.waiting_for() == {2}  # waited on from the start, overdue only later
    assert peers[0].missing(0.6) == {2} and peers[0].agreed is None
    peers[0].abandon()  # its agent left robot 2 out and wants no round: nothing is sent or overdue any more
    assert peers[0].round is None and peers[0].poll(0.7) is None and not peers[0].missing(0.7)


def team(spec: MissionSpec) -> dict[int, Allocation]:
    """Three robots' greedy allocations, each seeing the whole team up."""
    allocations = {k: Allocation(k, spec, "greedy", fitted_model()) for k in range(3)}
    for a in allocations.values():
        a.live = {0, 1, 2}
    return allocations


def agree(allocations: dict[int, Allocation], states: dict[int, tuple[float, ...]]) -> Assignment:
    """Poll the agents in turn, every message handed to the others, until each has agreed on the view
    it has now; the plan they agreed."""
    for _ in range(200):
        for k, a in allocations.items():
            msg, _ = a.poll(states[k])
            for other in (allocations[j] for j in allocations if j != k and msg is not None):
                other.on_message(msg)
        if all(not a.busy and a.plan_view == a.view(time.monotonic()) for a in allocations.values()):
            plans = [a.plan for a in allocations.values()]
            assert all(p == plans[0] for p in plans)
            return plans[0]
    raise AssertionError("the agents did not agree")


def tell(allocations: dict[int, Allocation], **task) -> None:
    """A task state, as every agent hears it (its sender too), with the beacons' word that the robot
    was at the goals it claims (as the world sends it)."""
    for a in allocations.values():
        a.on_task(TaskState(**task))
        for g in task.get("goals_reached", ()):
            a.on_beacon(GoalBeacon(robot=task["robot"], goal=g))


def test_a_round_waiting_on_a_robot_left_out_is_dropped_and_warned_of_once(caplog) -> None:
    """Issue #21: robot 1 rejoins, a round with it begins, and it does not answer. Left out, the view is
    the agreed plan's again, so no new round replaces the one waiting on it: kept, that round stayed
    under way, polled every few ms, each poll warning again (6,160 warnings in one exploration). It is
    dropped instead, warned of once; robot 1, back later, is taken in again."""
    spec = generate(3, 2)
    allocations = {k: Allocation(k, spec, "greedy", fitted_model(), timeout=0.05) for k in (0, 2)}
    for a in allocations.values():
        a.live = {0, 2}
        a.suspect_for = 60.0  # no suspicion lapses in the test, however loaded the machine
    states = {k: (s.x, s.y, s.yaw, 1.0) for k, s in enumerate(spec.starts)}
    without = agree(allocations, states)

    def exchange() -> None:
        for k, a in allocations.items():
            msg, _ = a.poll(states[k])
            for other in (allocations[j] for j in allocations if j != k and msg is not None):
                other.on_message(msg)

    def warnings() -> dict[int, int]:
        """How many "did not answer" warnings each agent gave (all are of robot 1)."""
        told = [r.args for r in caplog.records if "did not answer" in r.msg]
        assert all(missing == 1 for _, missing in told)
        return {k: sum(by == k for by, _ in told) for k in allocations}

    caplog.set_level(logging.WARNING, logger="agents.allocation")
    for a in allocations.values():
        a.on_alive(Liveness(1, True))  # robot 1's agent is back, but it stays silent
    deadline = time.monotonic() + 10.0
    while min(warnings().values()) == 0 and time.monotonic() < deadline:
        exchange()
        time.sleep(0.005)
    assert warnings() == {0: 1, 2: 1}
    for _ in range(50):  # the agents poll on, as a busy agent does every 5 ms
        exchange()
        time.sleep(0.002)
    assert warnings() == {0: 1, 2: 1}
    for a in allocations.values():
        assert not a.busy and a.consensus.round is None and a.consensus.missing(time.monotonic()) == set()
        assert a.plan == without and a.plan_view == a.view(time.monotonic()) and 1 not in a.plan_view.members
    allocations[1] = Allocation(1, spec, "greedy", fitted_model(), timeout=0.05)
    for a in allocations.values():
        a.live, a.suspects = {0, 1, 2}, {}  # robot 1 answers now, its suspicion lapsed
    assert set(agree(allocations, states)) == {0, 1, 2}


def test_a_claim_of_a_goal_counts_only_once_its_beacon_saw_the_claimer_there() -> None:
    """Robot 1 (stolen credentials) claims every goal: no goal closes on its word, nor on a round of
    its that leaves them all closed. Its beacon's word for goal 0 closes goal 0 (in either order).
    An agent that restarted (it missed the claims and beacons) takes its peers' rounds' word."""
    spec = generate(3, 2)
    allocations = team(spec)
    a = allocations[0]
    a.on_task(TaskState(robot=1, phase="to_goal", goals_reached=(0, 1, 2)))
    a.on_message(AllocMessage(robot=1, members=(0, 1, 2), open_goals=()))
    assert a.view(time.monotonic()).open_goals == (0, 1, 2)
    assert a.claims.unconfirmed() == {"1": [0, 1, 2]}
    a.on_beacon(GoalBeacon(robot=1, goal=0))
    a.on_beacon(GoalBeacon(robot=2, goal=1))  # robot 2 drove through goal 1, claiming nothing
    assert a.view(time.monotonic()).open_goals == (1, 2)
    restarted = Allocation(0, spec, "greedy", fitted_model(), joined_late=True)
    restarted.on_message(AllocMessage(robot=2, members=(0, 1, 2), open_goals=(1,)))
    assert restarted.view(time.monotonic()).open_goals == (1,)


def test_a_sighting_missed_while_out_of_reach_is_heard_again(hub) -> None:
    """The world tells every beacon sighting again each second, with the tick it happened at: a
    robot cut off (or stopped) when a peer reached a goal believes that claim once it hears again,
    instead of driving to the goal a second time (`dream faults run partition` did so)."""
    keys = Keys("beacon-test")
    spec = generate(1, 0)
    goal = spec.goals[0]
    with World(spec) as core, open_session(hub) as session:
        node = WorldNode(Bus(session, keys, "world"), core)
        core.place_robot(0, Pose2D(x=goal.x, y=goal.y, yaw=0.0))
        node.publish_truth()  # the sighting, heard by nobody
        heard: list[GoalBeacon] = []
        Bus(session, keys, "agent/0").subscribe(keys.beacon, GoalBeacon, heard.append)
        core.place_robot(0, spec.starts[0])  # it drives on
        for _ in range(round(REPEAT_S / spec.dt)):
            core.step({})
            node.publish_truth()
        deadline = time.monotonic() + 5
        while not heard and time.monotonic() < deadline:
            time.sleep(0.02)
    assert [(b.robot, b.goal, b.tick) for b in heard] == [(0, 0, 0)]


def test_the_first_step_waits_until_every_robot_of_the_plan_follows_it() -> None:
    """An agent that has agreed holds its first tick until its peers' task states show that they
    follow the plan too: until then a peer may still be settling the round."""
    spec = generate(3, 2)
    allocations = team(spec)
    agree(allocations, {k: (s.x, s.y, s.yaw, 1.0) for k, s in enumerate(spec.starts)})
    first = allocations[0]
    assert first.plan is not None and not first.team_follows
    first.on_task(TaskState(robot=1, phase="to_goal"))
    first.on_task(TaskState(robot=2, phase="waiting"))  # robot 2 has not agreed yet
    assert not first.team_follows
    first.on_task(TaskState(robot=2, phase="to_home"))
    assert first.team_follows


def test_a_round_leaves_out_the_docks_of_the_robots_it_leaves_out() -> None:
    """The failed `kill-agent` flight, agent by agent: robot 1 dies driving to its goal; a later round
    moves robot 2 to dock 0, robot 0's, where it docks; robot 2's agent leaves as the mission ends, and
    robot 0, alone in the last round, must stay on its dock, not be sent to robot 2's (nor to robot
    1's, the start it died near)."""
    spec = generate(3, 2)
    goals = [(g.x, g.y) for g in spec.goals]
    allocations = team(spec)

    def on_way(k: int, goal: int, frac: float) -> tuple[float, ...]:
        s, (gx, gy) = spec.starts[k], goals[goal]
        return s.x + frac * (gx - s.x), s.y + frac * (gy - s.y), float(np.arctan2(gy - s.y, gx - s.x)), 0.9

    first = agree(allocations, {k: (s.x, s.y, s.yaw, 1.0) for k, s in enumerate(spec.starts)})
    for k, (g, _) in first.items():
        tell(allocations, robot=k, phase="to_goal", goal=g, target_x=goals[g][0], target_y=goals[g][1])
    del allocations[1]
    for a in allocations.values():
        a.on_alive(Liveness(1, False))
    second = agree(allocations, {k: on_way(k, first[k][0], 0.3) for k in allocations})
    g0 = second[0][0]
    tell(allocations, robot=0, phase="to_home", goals_reached=(g0,), target_x=goals[g0][0], target_y=goals[g0][1])
    third = agree(allocations, {0: (*goals[g0], 0.0, 0.8), 2: on_way(2, second[2][0], 0.7)})
    assert third[2][1] == 0 and third[0][0] is not None  # robot 2 is moved to robot 0's dock
    (g2, d2), (_, d0) = third[2], third[0]
    tell(allocations, robot=2, phase="home", goals_reached=(g2,), target_x=spec.homes[d2].x, target_y=spec.homes[d2].y)
    tell(
        allocations,
        robot=0,
        phase="home",
        goals_reached=(g0, third[0][0]),
        target_x=spec.homes[d0].x,
        target_y=spec.homes[d0].y,
    )
    del allocations[2]
    allocations[0].on_alive(Liveness(2, False))
    last = agree(allocations, {0: (spec.homes[d0].x, spec.homes[d0].y, 0.0, 0.7)})
    assert last == {0: (None, d0)}
    assert allocations[0].plan_view.members == (0,) and allocations[0].plan_view.taken == (0, 1)


def test_a_robot_left_out_keeps_the_dock_it_is_on_or_bound_for() -> None:
    """The first plan sends robot 1 to dock 2; robot 1 is then left out. Not answering while it drives
    to its goal, it keeps dock 2. Dead on its way to its goal, it keeps its own dock, the start it
    left; dead on its way home or at home, dock 2, and so after it set out again from there. Stopped
    for good (an empty battery), it keeps the dock it was bound for."""
    spec = generate(3, 606)
    allocations = team(spec)
    assert agree(allocations, {k: (s.x, s.y, s.yaw, 1.0) for k, s in enumerate(spec.starts)})[1] == (1, 2)
    a, dock2 = allocations[0], {"target_x": spec.homes[2].x, "target_y": spec.homes[2].y}
    goal1 = {"goal": 1, "target_x": spec.goals[1].x, "target_y": spec.goals[1].y}

    def taken(**task) -> tuple[int, ...]:
        a.on_task(TaskState(robot=1, **task))
        view = a.view(time.monotonic())
        assert view.members == (0, 2)
        return view.taken

    a.suspects[1] = time.monotonic() + 60
    assert taken(phase="to_goal", **goal1) == (2,)
    a.on_alive(Liveness(1, False))
    assert taken(phase="to_goal", **goal1) == (1,)
    assert taken(phase="to_home", **dock2) == (2,)
    assert taken(phase="home", **dock2) == (2,)
    assert taken(phase="to_goal", **goal1) == (2,)
    a.on_alive(Liveness(1, True))
    assert taken(phase="stopped", **dock2) == (2,)


def test_a_dock_heard_late_to_be_kept_by_a_robot_left_out_starts_a_new_round() -> None:
    """Robot 1's agent vanishes before its peers hear that it reached its goal and drives home to dock
    2: the round without it keeps robot 1's own dock out, and gives dock 2 to a member. The task state
    heard then starts a new round, which keeps dock 2 out."""
    spec = generate(3, 606)
    allocations = team(spec)
    starts = {k: (s.x, s.y, s.yaw, 1.0) for k, s in enumerate(spec.starts)}
    first = agree(allocations, starts)
    assert first[1] == (1, 2)
    for k, (g, _) in first.items():
        tell(allocations, robot=k, phase="to_goal", goal=g, target_x=spec.goals[g].x, target_y=spec.goals[g].y)
    del allocations[1]
    for a in allocations.values():
        a.on_alive(Liveness(1, False))
    second = agree(allocations, starts)
    assert allocations[0].plan_view.taken == (1,) and 2 in {d for _, d in second.values()}
    tell(allocations, robot=1, phase="to_home", goals_reached=(1,), target_x=spec.homes[2].x, target_y=spec.homes[2].y)
    third = agree(allocations, starts)
    assert allocations[0].plan_view.taken == (2,) and {d for _, d in third.values()} == {0, 1}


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
        world = dataclasses.replace(spec, sender="world")  # only the world may answer for the mission
        queryable = session.declare_queryable(keys.mission, lambda q: q.reply(keys.mission, encode(world)))
        bus.subscribe(keys.reports, ProcessReport, on_report)
        agents = [
            spawn(
                "agent",
                "--id",
                str(k),
                "--run",
                keys.run,
                "--connect",
                endpoint,
                "--soc",
                "0.9",
                "--battery-model",
                "spm",
            )
            for k in range(5)
        ]
        try:
            rounds_seen = threading.Event()
            seen: set[int] = set()

            def on_alloc(sample) -> None:
                seen.add(int(str(sample.key_expr).rsplit("/", 1)[1]))
                if len(seen) == 5:
                    rounds_seen.set()

            sub = session.declare_subscriber(keys.alloc("*"), on_alloc)
            assert rounds_seen.wait(120), f"allocation messages only from {sorted(seen)}"
            time.sleep(2.0)  # let the round finish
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
    assert sorted(g for g, _ in plan.values()) == list(range(5)) and sorted(d for _, d in plan.values()) == list(
        range(5)
    )
    assert all(rs[0]["members"] == [0, 1, 2, 3, 4] for rs in rounds.values())


def test_the_benchmark_round_alone_agrees_across_real_processes(endpoint) -> None:
    """`dream bench system`'s round without a fleet: three member processes, real Zenoh peers, agree."""
    from benchmarks.rounds_alone import one_round

    result = one_round(3, 10.0, 0, "greedy", endpoint)
    assert result["agreed"] and result["n"] == 3 and 0 < result["p50"] <= result["p99"]


def test_an_agent_that_woke_from_a_stop_holds_still_and_the_team_plans_again() -> None:
    """Paused past its lease, a robot's goal may have been shared out: on waking it waits (and starts
    no round for WAKE_SETTLE_S, while what it knows of its peers may be stale), and its call for a
    round brings the whole team (same members) to a new one, whose plan it then follows."""
    spec = generate(3, 2)
    allocations = team(spec)
    states = {k: (s.x, s.y, s.yaw, 1.0) for k, s in enumerate(spec.starts)}
    first = agree(allocations, states)
    view = allocations[1].view(time.monotonic())
    assert not allocations[1].needs_round(view)
    tasks = TaskFollower.for_robot(spec, 1, allocated=True)
    tasks.assign([(first[1][0], 0.0, 0.0)], (spec.homes[first[1][1]].x, spec.homes[first[1][1]].y))
    tasks.wait()
    allocations[1].woke()
    assert tasks.phase == "waiting" and tasks.target[0] == -1
    assert allocations[1].needs_round(allocations[1].view(time.monotonic()))
    assert allocations[1].poll(states[1]) == (None, None)
    allocations[1].woke_at -= WAKE_SETTLE_S  # as if the settling time had passed
    again = agree(allocations, states)  # its peers follow the raised generation
    assert set(again) == {0, 1, 2} and {a.plan_view.generation for a in allocations.values()} == {1}
