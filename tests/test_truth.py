"""The ground-truth checker: a run is judged by what the world logged, never by what an agent says.

Scripted missions run the real PyBullet world core and the agents' own task follower; their messages
go through the logger's MCAP writer into a real file, which the checker reads back. One real
`dream run` shows the world logging its truth and the summary taking its verdicts from it.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from conftest import dream_run
from mcap.reader import make_reader

from agents.tasks import TaskFollower
from logs.logger import McapLog, Record
from logs.stream import read_stream
from logs.truth import TruthReader, judge
from protocol.keys import Keys
from protocol.messages import (
    BatteryState,
    Message,
    MissionSpec,
    Obstacle,
    Odometry,
    Pose2D,
    TaskState,
    WorldTruth,
    decode,
    encode,
)
from world.core import World

KEYS = Keys("truth")


class Log:
    """Messages as the processes would publish them, into an MCAP file the way the logger writes it."""

    def __init__(self, path: Path) -> None:
        self.out = McapLog(path)
        self.seq: dict[str, int] = {}

    def put(self, key: str, sender: str, msg: Message) -> None:
        self.seq[sender] = self.seq.get(sender, -1) + 1
        now = time.time_ns()
        self.out.write(Record(key, encode(dataclasses.replace(msg, sender=sender, seq=self.seq[sender])), now, now))

    def task(self, k: int, follower: TaskFollower, stamp: float) -> None:
        goal, tx, ty = follower.target
        self.put(
            KEYS.task(k),
            f"agent/{k}",
            TaskState(
                stamp=stamp,
                robot=k,
                phase=follower.phase,
                goal=goal,
                target_x=tx,
                target_y=ty,
                goals_reached=tuple(follower.reached),
            ),
        )


def fly(
    path: Path,
    spec: MissionSpec,
    commands: dict[int, tuple[float, float]],
    ticks: int,
    followers: dict[int, TaskFollower] | None = None,
) -> Log:
    """Step a real world `ticks` times under fixed `commands`, logging the mission, the world's truth
    of each tick and, for the robots with a task follower (the agent's), their task states on every
    change, as an agent sends them; such a robot stops once its follower has no goal left."""
    followers = followers or {}
    log = Log(path)
    log.put(KEYS.mission, "world", spec)
    with World(spec) as world:
        for k, f in followers.items():
            log.task(k, f, 0.0)
        for _ in range(ticks):
            log.put(KEYS.truth, "world", world.truth())
            for k, f in followers.items():
                r = world.robots[k]
                if f.update(r.x, r.y, world.sim_time):
                    log.task(k, f, world.sim_time)
            world.step({k: c for k, c in commands.items() if k not in followers or followers[k].phase == "to_goal"})
    return log


def spec_of(
    starts: list[tuple[float, float]], goals: list[tuple[float, float]], obstacles: tuple[Obstacle, ...] = ()
) -> MissionSpec:
    poses = tuple(Pose2D(x=x, y=y) for x, y in starts)
    return MissionSpec(
        arena=10.0,
        dt=0.1,
        obstacles=obstacles,
        starts=poses,
        homes=poses,
        goals=tuple(Pose2D(x=x, y=y) for x, y in goals),
        assignment=tuple(range(len(goals))),
    )


def test_driving_through_a_goal_or_claiming_one_is_not_reaching_it(tmp_path: Path) -> None:
    """Robot 0 heads for goal 0 straight through goal 1's area; robot 1 stands at its dock and claims
    goal 1. Only robot 0's arrival at goal 0 counts; robot 1's claim is listed as unconfirmed."""
    spec = spec_of(starts=[(-3.0, 0.0), (3.0, 3.0)], goals=[(-1.0, 0.0), (-2.0, 0.0)])
    follower = TaskFollower.for_robot(spec, 0)
    path = tmp_path / "through.mcap"
    log = fly(path, spec, {0: (0.5, 0.0)}, ticks=60, followers={0: follower})
    log.put(
        KEYS.task(1),
        "agent/1",
        TaskState(stamp=1.0, robot=1, phase="to_home", goal=-1, target_x=3.0, target_y=3.0, goals_reached=(1,)),
    )
    log.out.close()
    assert follower.reached == [0]  # the agent's own rule: it claims goal 0 when it gets there
    reader = TruthReader()
    read_stream(path, reader.on_message)
    assert any(t.goal[0] == 1 for t in reader.truths), "robot 0 did pass through goal 1's area"

    truth = judge(path)
    assert truth.ticks == 60 and truth.last_tick == 59
    assert truth.reached_by == {0: [0]}
    assert truth.robot(0).goals == [0] and truth.robot(0).unconfirmed == []
    assert truth.robot(1).goals == [] and truth.robot(1).unconfirmed == [1]
    assert truth.robot(1).home and truth.robot(1).dock == 1
    assert not truth.robot(0).home and truth.robot(0).why == "last task state: to_home"


def test_a_robot_driven_into_an_obstacle_collides_and_is_stranded_in_the_truth(tmp_path: Path) -> None:
    """A box 1 m ahead: the world stops the robot at it and counts one collision; the robot ends away
    from its dock, stranded, and its flat battery (its agent's word) says why."""
    box = Obstacle(shape="box", x=1.0, y=0.0, size_x=0.5, size_y=2.0)
    spec = spec_of(starts=[(0.0, 0.0), (-3.0, 3.0)], goals=[], obstacles=(box,))
    log = fly(tmp_path / "hit.mcap", spec, {0: (0.5, 0.0)}, ticks=40)
    log.put(KEYS.battery(0), "agent/0", BatteryState(stamp=3.9, robot=0, soc=0.0, depleted=True))
    log.out.close()

    truth = judge(tmp_path / "hit.mcap")
    hit, idle = truth.robot(0), truth.robot(1)
    assert hit.collisions == 1 and hit.contact_ticks and hit.contact_ticks[0] > 5
    assert hit.stranded and hit.why == "battery depleted"
    assert idle.collisions == 0 and idle.contact_ticks == [] and idle.home


def test_a_world_killed_mid_run_is_judged_by_its_truth_up_to_the_kill(tmp_path: Path) -> None:
    """The world dies at tick 20, its robot short of the goal; later its agent claims the goal anyway.
    The truth up to the kill decides: the claim does not count, the robot is away from its dock, and
    a file torn at its end (no footer) is read up to the damage."""
    spec = spec_of(starts=[(-3.0, 0.0)], goals=[(-1.0, 0.0)])
    follower = TaskFollower.for_robot(spec, 0)
    log = fly(tmp_path / "whole.mcap", spec, {0: (0.5, 0.0)}, ticks=20, followers={0: follower})
    assert follower.reached == []
    log.put(
        KEYS.task(0),
        "agent/0",
        TaskState(stamp=4.0, robot=0, phase="to_home", goal=-1, target_x=-3.0, target_y=0.0, goals_reached=(0,)),
    )
    for _ in range(300):  # more of the agent's chatter, so that the claim is in a chunk on disk
        log.put(KEYS.battery(0), "agent/0", BatteryState(stamp=4.0, robot=0, soc=0.5))
    log.out._file.flush()  # what a logger killed now leaves on disk: its written chunks, no footer
    path = tmp_path / "killed.mcap"
    path.write_bytes(log.out.path.read_bytes())
    log.out.close()

    truth = judge(path)
    assert not read_stream(path).complete
    assert truth.last_tick == 19
    assert truth.reached_by == {} and truth.robot(0).unconfirmed == [0]
    assert truth.robot(0).stranded and truth.robot(0).collisions == 0


def test_a_real_run_is_judged_by_the_truth_the_world_logged(tmp_path: Path) -> None:
    """`dream run` in the ideal world: the world logs one truth a tick (and one for where its last step
    left the robots), each the same pose as that tick's odometry; the summary's verdicts are the checker's."""
    summary = dream_run(tmp_path, "--robots", "2", "--seed", "4", "--world", "ideal")
    path, keys = Path(summary["mcap"]), Keys(summary["run"])
    truths: list[WorldTruth] = []
    odom: dict[tuple[int, int], Odometry] = {}
    with path.open("rb") as f:
        for _, _, message in make_reader(f).iter_messages(topics=[keys.truth, keys.odom(0), keys.odom(1)]):
            msg = decode(message.data)
            if isinstance(msg, WorldTruth):
                truths.append(msg)
            else:
                odom[msg.robot, msg.tick] = msg
    assert [t.tick for t in truths] == list(range(len(truths)))
    assert len(truths) == len(odom) // 2 + 1
    for t in truths[:-1]:
        for k in range(2):
            o = odom[k, t.tick]
            assert abs(t.x[k] - o.x) < 1e-5 and abs(t.y[k] - o.y) < 1e-5 and t.collisions[k] == o.collisions

    truth = judge(path)
    assert summary["truth"]["ticks"] == truth.ticks == len(truths) and not summary["truth"]["log_cut"]
    assert summary["reached_by"] == {str(g): rs for g, rs in truth.reached_by.items()} == summary["claimed_by"]
    assert sorted(truth.reached_by) == [0, 1] and all(len(rs) == 1 for rs in truth.reached_by.values())
    docks = [r["dock"] for r in summary["per_robot"]]
    assert docks == [truth.robot(0).dock, truth.robot(1).dock] and sorted(docks) == [0, 1]
    assert summary["robots_home"] == 2 and summary["collisions"] == summary["stranded"] == 0
