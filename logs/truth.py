"""What really happened in a run, from its MCAP log alone: the world's truth decides, not the agents.

The world logs a `WorldTruth` every tick (`world.process`): true poses, collisions and contacts, and
which goal and dock each robot is within the mission's `goal_radius` of. The agents' task states say
what each robot meant to do; they never decide what it did. Per robot:

- collisions: the world's count in its last logged truth (a world killed mid-run: the last one
  before the kill);
- goals: goal g counts as reached by robot r when a truth shows r within reach of g while r was
  heading for g: from a task state of r's that names g its target up to and including r's next task
  state from the same process run (an agent claims a goal in the very tick it arrives, and moves
  on; each incarnation's task states are taken in their own order). A robot that drives
  through another goal's area on its way elsewhere has not reached that goal; a claim
  (`goals_reached`) that no such truth bears out never counts, and is listed as `unconfirmed`.
  Exploring, the goals are frontier points of the agents' own making, which the world does not know:
  the point is the target the task state names, measured against the logged true pose;
- home: the last truth has r within reach of a dock (`dock` says which); stranded: it has not.
  `why` is a stranded robot's own last word (its battery cut off, its task phase): an explanation,
  never a verdict;
- localization: `ate_m`, the root mean square of the distance between r's pose estimates
  (`PoseEstimate`) and its true positions at the same ticks, and `final_error_m`, that distance at
  its last estimate.
"""

from __future__ import annotations

import math
from bisect import bisect_left, bisect_right
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from logs.stream import WIRE_ENCODING, read_stream
from protocol.identity import decode_from
from protocol.messages import BatteryState, DecodeError, Message, MissionSpec, PoseEstimate, TaskState, WorldTruth

#: Logged poses are float32: a few micrometres off in an arena of 10 m. Exploring, a robot that the
#: agent (float64) saw at exactly the goal radius must not be judged out of reach by that rounding.
POSE_SLACK_M = 1e-4
MAX_LISTED = 20  # contact ticks listed per robot (all collisions are counted)
WORLD_TOPICS: dict[str, type[Message]] = {"truth": WorldTruth, "mission": MissionSpec}
ROBOT_TOPICS: dict[str, type[Message]] = {"task": TaskState, "battery": BatteryState, "pose": PoseEstimate}


@dataclass
class RobotTruth:
    """One robot's verdict."""

    id: int
    collisions: int = 0
    contact_ticks: list[int] = field(default_factory=list)
    goals: list[int] = field(default_factory=list)  # truly reached
    unconfirmed: list[int] = field(default_factory=list)  # claimed, not borne out by the truth
    dock: int | None = None  # the dock the last truth has it at
    why: str | None = None  # for a stranded robot: what its agent last said
    ate_m: float | None = None  # None: no estimate at a tick with a truth
    final_error_m: float | None = None

    @property
    def home(self) -> bool:
        return self.dock is not None

    @property
    def stranded(self) -> bool:
        return self.dock is None


@dataclass
class Truth:
    """A run's verdict: per robot, and how much truth it rests on."""

    mission: MissionSpec | None
    robots: list[RobotTruth]
    ticks: int = 0  # truths logged (one a tick)
    last_tick: int | None = None  # the last tick they cover
    until_s: float | None = None  # ... in sim time
    rejected: int = 0  # truths without one entry per robot of the mission

    def robot(self, k: int) -> RobotTruth:
        """Robot `k`'s verdict; a robot the truth never saw has reached nothing and is not home."""
        return self.robots[k] if k < len(self.robots) else RobotTruth(k)

    @property
    def reached_by(self) -> dict[int, list[int]]:
        """Goal -> the robots that truly reached it (one each, in a mission that went right)."""
        out: dict[int, list[int]] = {}
        for r in self.robots:
            for g in r.goals:
                out.setdefault(g, []).append(r.id)
        return dict(sorted(out.items()))

    def coverage(self) -> dict:
        """How much truth there is, for a summary (JSON-ready)."""
        return {"ticks": self.ticks, "last_tick": self.last_tick, "until_s": self.until_s, "rejected": self.rejected}


def topic_type(topic: str) -> type[Message] | None:
    """The message type the checker reads from wire channel `topic`, or None for the rest."""
    parts = topic.split("/")
    if len(parts) == 4 and parts[0] == "dream" and parts[2] == "world":
        return WORLD_TOPICS.get(parts[3])
    if len(parts) == 5 and parts[0] == "dream" and parts[2] == "robot":
        return ROBOT_TOPICS.get(parts[4])
    return None


class TruthReader:
    """Gathers what the verdict needs from a log's messages: pass `on_message` to `read_stream`, so
    that a caller reading the file for other reasons reads it once."""

    def __init__(self) -> None:
        self.mission: MissionSpec | None = None
        self.truths: list[WorldTruth] = []
        self.tasks: dict[int, list[TaskState]] = defaultdict(list)  # in log order: each agent's own order
        self.battery: dict[int, BatteryState] = {}
        self.poses: dict[int, dict[int, tuple[float, float]]] = defaultdict(dict)  # robot -> tick -> estimate

    def on_message(self, schema, channel, record) -> None:
        kind = topic_type(channel.topic) if channel.message_encoding == WIRE_ENCODING else None
        if kind is None:
            return
        try:
            msg = decode_from(channel.topic, record.data, kind)
        except DecodeError:  # garbage, or a message speaking for someone else: not evidence
            return
        if isinstance(msg, WorldTruth):
            self.truths.append(msg)
        elif isinstance(msg, MissionSpec):
            self.mission = self.mission or msg
        elif isinstance(msg, TaskState):
            self.tasks[msg.robot].append(msg)
        elif isinstance(msg, BatteryState):
            self.battery[msg.robot] = msg
        elif isinstance(msg, PoseEstimate):  # the last of `ROBOT_TOPICS`, `WORLD_TOPICS`
            self.poses[msg.robot][msg.tick] = (msg.x, msg.y)

    def verdict(self) -> Truth:
        spec = self.mission
        if spec is None:  # a world that died before its first tick: nothing to judge by
            return Truth(None, [])
        n = len(spec.starts)
        truths = sorted((t for t in self.truths if _whole(t, n)), key=lambda t: t.tick)
        stamps = [t.stamp for t in truths]
        robots = [RobotTruth(k) for k in range(n)]
        for r in robots:
            if truths:
                last = truths[-1]
                r.collisions = last.collisions[r.id]
                r.dock = last.dock[r.id] if last.dock[r.id] >= 0 else None
                r.contact_ticks = [t.tick for t in truths if r.id in t.in_contact][:MAX_LISTED]
            r.goals = sorted(self._reached(r.id, truths, stamps, spec))
            claimed = {g for task in self.tasks.get(r.id, ()) for g in task.goals_reached}
            r.unconfirmed = sorted(claimed - set(r.goals))
            if r.stranded:
                r.why = self._why(r.id)
            r.ate_m, r.final_error_m = self._localization(r.id, truths)
        return Truth(
            spec,
            robots,
            len(truths),
            truths[-1].tick if truths else None,
            truths[-1].stamp if truths else None,
            len(self.truths) - len(truths),
        )

    def _reached(self, k: int, truths: list[WorldTruth], stamps: list[float], spec: MissionSpec) -> set[int]:
        """The goals robot `k` was truly within reach of while heading for them (the module's rule)."""
        fixed = bool(spec.goals)
        out: set[int] = set()
        for task, after in self._in_turn(k):
            if task.phase != "to_goal" or task.goal < 0 or task.goal in out:
                continue
            end = after.stamp if after is not None else math.inf
            for t in truths[bisect_left(stamps, task.stamp) : bisect_right(stamps, end)]:
                if (
                    t.goal[k] == task.goal
                    if fixed
                    else math.hypot(t.x[k] - task.target_x, t.y[k] - task.target_y) <= spec.goal_radius + POSE_SLACK_M
                ):
                    out.add(task.goal)
                    break
        return out

    def _in_turn(self, k: int) -> list[tuple[TaskState, TaskState | None]]:
        """Each of robot `k`'s task states with the next one from the same process run (incarnation):
        one that stolen credentials forge beside the real one is a stream of its own, and interleaved
        they would cut each other's windows short. A run's last task state lasts until the first of a
        run that begins after it (a restarted agent's), if any."""
        tasks = self.tasks.get(k, [])
        runs: dict[int, list[int]] = defaultdict(list)  # incarnation -> its task states' log positions
        for i, task in enumerate(tasks):
            runs[task.incarnation].append(i)
        starts = sorted(run[0] for run in runs.values())
        pairs: list[tuple[TaskState, TaskState | None]] = []
        for run in runs.values():
            later = [s for s in starts if s > run[-1]]  # a run that begins after this one's last word
            ends = [*run[1:], later[0] if later else None]
            pairs += [(tasks[i], None if j is None else tasks[j]) for i, j in zip(run, ends)]
        return pairs

    def _localization(self, k: int, truths: list[WorldTruth]) -> tuple[float | None, float | None]:
        """Robot `k`'s ATE and final error (m) against the truths of the ticks it estimated."""
        poses = self.poses.get(k, {})
        errors = [math.hypot(poses[t.tick][0] - t.x[k], poses[t.tick][1] - t.y[k]) for t in truths if t.tick in poses]
        if not errors:
            return None, None
        return round(math.sqrt(sum(e * e for e in errors) / len(errors)), 4), round(errors[-1], 4)

    def _why(self, k: int) -> str:
        battery, tasks = self.battery.get(k), self.tasks.get(k)
        if battery is not None and battery.depleted:
            return "battery depleted"
        return f"last task state: {tasks[-1].phase}" if tasks else "no task state"


def _whole(t: WorldTruth, robots: int) -> bool:
    """One entry per robot in every per-robot tuple."""
    return all(len(a) == robots for a in (t.x, t.y, t.yaw, t.collisions, t.goal, t.dock))


def judge(path: Path) -> Truth:
    """The verdict of the run logged in `path` (a torn file too: up to the damage)."""
    reader = TruthReader()
    read_stream(path, reader.on_message)
    return reader.verdict()
