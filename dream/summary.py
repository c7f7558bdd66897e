"""The summary of a run, judged by the world's logged truth (`logs.truth`): per robot and for the
fleet, with what the agents said beside it; and its printed form."""

from __future__ import annotations

import dataclasses
import json
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

from agents.agent import AgentReport
from base.stats import percentiles
from dream.config import FleetConfig
from dream.faults.record import Publisher, envelope
from dream.monitor import ENDED, Monitor
from dream.supervisor import Memory
from logs.stream import WIRE_ENCODING, read_stream
from logs.truth import TruthReader
from protocol.identity import decode_from, speaker
from protocol.messages import DecodeError, ProcessReport

#: What is sent best-effort on the realtime clock (its publisher drops a message rather than wait on a
#: congested link): the world's clock, odometry and scans (`world.process`). On the lockstep clock the
#: world blocks on these too (`Bus(block_all=True)`); every agent declares all its keys reliable before
#: it joins (`agents.agent`), so its pose estimates' later `reliable=False` changes nothing.
REALTIME_BEST_EFFORT = ("world/clock", "robot/*/odom", "robot/*/scan")


@dataclass
class Journey:
    """What a robot's journey to home cost: sim time of arrival, distance, turning, energy."""

    time_s: float
    distance_m: float
    turn_rad: float
    energy_wh: float


@dataclass
class Idle:
    """What waiting at home cost a robot after its journey."""

    time_s: float
    energy_wh: float


@dataclass
class RobotSummary:
    """One robot's run: goals and home as the truth has them, its battery as its agent reported it."""

    id: int
    goals_reached: int
    goals: list[int]
    distance_m: float
    collisions: int
    home: bool
    dock: int | None
    soc_start: float
    soc_end: float | None  # None: no battery state heard
    energy_wh: float
    stranded: bool
    why_stranded: str | None
    unconfirmed_goals: list[int]  # claimed, and the truth says otherwise
    journey: Journey | None  # None: it never got home
    idle: Idle | None
    ate_m: float | None  # localization: RMSE of its pose estimates against the truth (`logs.truth`)
    final_error_m: float | None  # ... at its last estimate


@dataclass
class TakenFromClaims:
    """What a log cut short holds no trace of, taken from the agents' word: goals per robot, robots home."""

    goals: dict[str, list[int]]
    home: list[int]


@dataclass
class TruthSummary:
    """How much logged truth the verdict rests on (`logs.truth.Truth.coverage`), and what it lacked."""

    ticks: int
    last_tick: int | None
    until_s: float | None
    rejected: int
    log_cut: bool
    taken_from_claims: TakenFromClaims


@dataclass
class AllocationSummary:
    """What the agents' rounds took: how many, how long to agree, whether they ended with the same assignment."""

    method: str
    rounds: int
    first_agreed_ms: dict[str, float]  # `base.stats.percentiles`
    all_agreed_ms: dict[str, float]
    same_final_assignment: bool
    first_assignment: dict[str, list[int | None]] | None  # robot -> (goal, or None for none left; dock)
    final_assignment: dict[str, list[int | None]] | None


@dataclass
class ProcessesSummary:
    """What the fleet's processes cost: memory, and the agents' start-up. PSS counts each shared page
    once, split among its sharers (RSS counts it in full in each): forked agents share most of theirs."""

    agent_rss_mb: dict[str, float]
    agent_pss_mb: dict[str, float]
    world_rss_mb: float
    agent_startup_s: dict[str, float]
    fleet_up_s: float | None  # from `dream run`'s start to the last agent live (None: not all joined)


@dataclass
class MessageCount:
    """Raw messages of one kind: published (the processes' final reports; for one that sent none, up
    to its last message logged), logged, and lost: published and missing from the log, by their
    sequence numbers. `published == logged + lost`."""

    published: int
    logged: int
    lost: int
    lost_by_sender: dict[str, int]  # only the senders that lost some


@dataclass
class MessagesSummary:
    """Every raw message of the run, sent reliably (a congested link makes its publisher wait) or
    best-effort (it drops the message instead)."""

    reliable: MessageCount
    best_effort: MessageCount
    best_effort_topics: list[str]  # what was sent best-effort in this run: none on the lockstep clock
    unnumbered: int  # logged, naming no sender that may speak on its key (a rogue's garbage): in no kind


def topic_family(topic: str) -> str:
    """A wire topic less its run prefix, robot indices as `*`: `robot/*/scan`, `world/clock`."""
    parts = topic.split("/")[2:]
    if len(parts) == 3 and parts[0] == "robot":
        parts[1] = "*"
    return "/".join(parts)


class MessageCounter:
    """Who published what, from the envelope every raw message carries (sender, incarnation and a
    sequence number counted per incarnation): pass `on_message` to `read_stream`. Only the envelope
    is read (a whole decode of every message takes some three times as long as reading the log)."""

    def __init__(self, best_effort: tuple[str, ...]) -> None:
        self.best_effort = best_effort
        self.seqs: dict[Publisher, set[int]] = defaultdict(set)
        self.logged: dict[tuple[str, bool], int] = defaultdict(int)  # (sender, best-effort) -> logged
        self.reported: dict[Publisher, int] = {}  # what each incarnation's logged report says it published
        self.unnumbered = 0

    def on_message(self, schema, channel, record) -> None:
        if channel.message_encoding != WIRE_ENCODING:
            return
        numbered = envelope(record.data)
        try:
            bound = speaker(channel.topic)
        except DecodeError:
            bound = None
        if numbered is None or bound is None or bound[0] != numbered[0][0]:
            self.unnumbered += 1
            return
        who, seq = numbered
        self.seqs[who].add(seq)
        self.logged[(who[0], topic_family(channel.topic) in self.best_effort)] += 1
        if channel.topic.split("/")[2] == "report":
            try:
                self.reported[who] = decode_from(channel.topic, record.data, ProcessReport).published
            except DecodeError:
                pass

    def tally(self, heard: dict[Publisher, int], reliable_missing: dict[str, int]) -> MessagesSummary:
        """`heard`: what each process's final report said it published, as `dream run` heard it (the
        log may lack it). A sender that sends both kinds (the world on the realtime clock) has its
        losses put down as best-effort, less `reliable_missing`: its reliable messages that the log
        shows missing by their own numbering (the world's truth, one per tick)."""
        lost: dict[str, int] = defaultdict(int)
        published: dict[str, int] = defaultdict(int)
        for who in sorted({*self.seqs, *heard}):
            seen = self.seqs.get(who, set())
            n = heard.get(who) or self.reported.get(who) or max(seen, default=-1) + 1
            published[who[0]] += n
            lost[who[0]] += n - sum(s < n for s in seen)
        counts = {kind: MessageCount(0, 0, 0, {}) for kind in (False, True)}
        for sender in sorted(published):
            kinds = [be for be in (False, True) if self.logged.get((sender, be))] or [False]
            split = {kinds[0]: lost[sender]}
            if len(kinds) == 2:
                split[False] = min(lost[sender], reliable_missing.get(sender, 0))
                split[True] = lost[sender] - split[False]
            for be in (False, True):
                c, logged, gone = counts[be], self.logged.get((sender, be), 0), split.get(be, 0)
                c.logged += logged
                c.lost += gone
                # one kind: as reported; two: the report's count split as the log and the losses show it
                c.published += published[sender] if len(kinds) == 1 and be in kinds else logged + gone
                if gone:
                    c.lost_by_sender[sender] = gone
        return MessagesSummary(
            reliable=counts[False],
            best_effort=counts[True],
            best_effort_topics=list(self.best_effort),
            unnumbered=self.unnumbered,
        )


@dataclass
class RunSummary:
    """A run's summary, judged by the world's logged truth; `to_dict` is the JSON of `dream run
    --summary` (its schema: docs/summary.schema.json, made by `dream schema`)."""

    run: str
    robots: int
    seed: int
    clock: str
    world_model: str  # realistic: sensors and motors that err; ideal: exact
    localization: str  # the agents': slam or odometry
    policy: str
    mission: str
    goals_total: int | None  # none fixed when exploring
    goals_reached: int
    goals_dropped: int
    coverage: float | None  # of the shared map (`Monitor.map_score`); None: no mission heard
    map_iou: float | None
    reached_by: dict[str, list[int]]  # goal -> the robots that truly reached it
    claimed_by: dict[str, list[int]]  # ... and that said so
    robots_home: int
    collisions: int
    stranded: int
    energy_wh: float
    sim_time_s: float
    wall_time_s: float
    messages_published: int
    messages_logged: int
    messages: MessagesSummary  # ... by kind, with what was lost
    mcap: str
    logger: dict[str, Any]  # the logger's last word (`logs.logger.Logger.stats`)
    truth: TruthSummary
    channels: int
    reports: list[str]
    world: dict[str, Any]  # the world's final report, less its per-robot part
    allocation: AllocationSummary
    agent_reports: dict[str, AgentReport]
    processes: ProcessesSummary
    per_robot: list[RobotSummary]
    # set by `fly` once the fleet has exited
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    stalled: bool = False
    interrupted: bool = False
    ended: str = "complete"  # why the mission ended: a key of `ENDED`

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def summarize(
    cfg: FleetConfig,
    monitor: Monitor,
    wall: float,
    memory: dict[str, Memory],
    startup: list[float],
    fleet_up: float | None,
    logger: dict,
) -> RunSummary:
    """`memory`: each live child's at the end; `startup`: each agent's, from its start to live;
    `logger`: what the logger last said it had written and dropped (`wait_logged`)."""
    world_report = monitor.reports.get("world")
    world: dict[str, Any] = (
        json.loads(world_report.extra) if world_report else {"per_robot": [], "sim_time_s": monitor.sim_time}
    )
    by_id = {r["id"]: r for r in world["per_robot"]}
    # Goals, homes, collisions and strandings are the world's logged truth (`logs.truth`), never what
    # the agents say. Only a log cut short (its logger killed, or out of room on its disk: it dropped
    # messages) cannot show the rest of the run: there the agents' word is taken for what the log holds
    # no trace of (goals claimed after its end, and being home), and `truth.taken_from_claims` lists it.
    reader = TruthReader()
    counter = MessageCounter(REALTIME_BEST_EFFORT if cfg.world.clock == "realtime" else ())

    def on_message(schema, channel, record) -> None:
        reader.on_message(schema, channel, record)
        counter.on_message(schema, channel, record)

    log_info = read_stream(cfg.out, on_message) if cfg.out.exists() else None
    truth = reader.verdict()
    cut = log_info is not None and (not log_info.complete or logger.get("dropped", 0) > 0)
    logged_claims = {k: {g for t in tasks for g in t.goals_reached} for k, tasks in reader.tasks.items()}
    later = {k: sorted(gs - logged_claims.get(k, set())) for k, gs in monitor.reached.items()} if cut else {}
    logged = log_info.wire_messages if log_info else 0  # raw channels: what was published
    channels = log_info.wire_channels if log_info else 0
    per_robot: list[RobotSummary] = []
    for k in range(cfg.robots):
        task = monitor.tasks.get(k)
        w = by_id.get(k, {})
        last, arrived = monitor.battery.get(k), monitor.arrived.get(k)
        seen = truth.robot(k)
        home = bool(task and task.phase == "home") if cut else seen.home
        goals = sorted({*seen.goals, *later.get(k, ())})
        per_robot.append(
            RobotSummary(
                id=k,
                goals_reached=len(goals),
                goals=goals,
                distance_m=w.get("distance_m", task.distance_m if task else 0.0),
                collisions=seen.collisions,
                home=home,
                dock=seen.dock,
                soc_start=cfg.soc_per_robot[k] if cfg.soc_per_robot else 1.0,
                soc_end=round(last.soc, 4) if last else None,
                energy_wh=round(last.energy_wh, 4) if last else 0.0,
                stranded=not home,
                why_stranded=None if home else seen.why,
                unconfirmed_goals=seen.unconfirmed,
                journey=Journey(
                    time_s=arrived.stamp,
                    distance_m=round(arrived.distance_m, 3),
                    turn_rad=round(arrived.turn_rad, 3),
                    energy_wh=round(arrived.energy_wh, 5),
                )
                if arrived
                else None,
                idle=Idle(
                    time_s=round(last.stamp - arrived.stamp, 3),
                    energy_wh=round(last.energy_wh - arrived.energy_wh, 5),
                )
                if arrived and last
                else None,
                ate_m=seen.ate_m,
                final_error_m=seen.final_error_m,
            )
        )
    reached_by = truth.reached_by
    for k, goals in later.items():
        for g in set(goals) - set(truth.robot(k).goals):
            reached_by.setdefault(g, []).append(k)
    score = monitor.map_score()
    return RunSummary(
        run=cfg.run,
        robots=cfg.robots,
        seed=cfg.world.seed,
        clock=cfg.world.clock,
        world_model=cfg.world.world_model,
        localization=cfg.localization,
        policy=cfg.agent.policy,
        mission=cfg.world.mission,
        goals_total=monitor.goals,
        goals_reached=sum(r.goals_reached for r in per_robot),
        goals_dropped=sum(len(g) for g in monitor.dropped.values()),
        coverage=score["coverage"],
        map_iou=score["map_iou"],
        reached_by={str(g): sorted(rs) for g, rs in sorted(reached_by.items())},
        claimed_by={str(g): rs for g, rs in sorted(monitor.reached_by.items())},
        robots_home=sum(r.home for r in per_robot),
        collisions=sum(r.collisions for r in per_robot),
        stranded=sum(r.stranded for r in per_robot),
        energy_wh=round(sum(r.energy_wh for r in per_robot), 4),
        sim_time_s=round(world.get("sim_time_s", monitor.sim_time), 3),
        wall_time_s=round(wall, 3),
        messages_published=sum(r.published for r in monitor.reports.values()),
        messages_logged=logged,
        messages=counter.tally(
            {(r.sender, r.incarnation): r.published for r in monitor.reports.values()},
            {"world": missing_truth(reader)},
        ),
        mcap=str(cfg.out),
        logger=logger,
        truth=TruthSummary(
            **truth.coverage(),
            log_cut=cut,
            taken_from_claims=TakenFromClaims(
                goals={str(k): gs for k, gs in sorted(later.items()) if gs},
                home=[r.id for r in per_robot if r.home] if cut else [],
            ),
        ),
        channels=channels,
        reports=sorted(monitor.reports),
        world={k: v for k, v in world.items() if k != "per_robot"},
        allocation=allocation_summary(cfg, monitor),
        agent_reports=dict(sorted(monitor.agent_reports.items())),
        processes=ProcessesSummary(
            agent_rss_mb=percentiles([m.rss_mb for r, m in memory.items() if r.startswith("agent")]),
            agent_pss_mb=percentiles([m.pss_mb for r, m in memory.items() if r.startswith("agent")]),
            world_rss_mb=round(memory["world"].rss_mb, 1) if "world" in memory else 0.0,
            agent_startup_s=percentiles(startup),
            fleet_up_s=None if fleet_up is None else round(fleet_up, 2),
        ),
        per_robot=per_robot,
    )


def missing_truth(reader: TruthReader) -> int:
    """The world's reliable messages that the log shows missing by their own numbering: a truth for
    each tick up to the last one logged, and the mission."""
    ticks = {t.tick for t in reader.truths}
    return (max(ticks, default=-1) + 1 - len(ticks)) + (reader.mission is None)


def allocation_summary(cfg: FleetConfig, monitor: Monitor) -> AllocationSummary:
    """What the agents' rounds took, from their reports: how many, how long to agree, whether the
    agents ended with the same assignment."""
    rounds = {k: r.allocation for k, r in monitor.agent_reports.items()}
    first = [rs[0]["agreed_ms"] for rs in rounds.values() if rs]
    # The final round is the latest one agreed; the robots it left out (one that stopped for good,
    # say) keep an older plan, and rightly so: only its members must end with its assignment.
    final = max((rs[-1] for rs in rounds.values() if rs), key=lambda r: r["agreed_at"], default=None)
    last = {
        json.dumps(rounds[f"agent/{k}"][-1]["assignment"], sort_keys=True) if rounds.get(f"agent/{k}") else None
        for k in (final["members"] if final else [])
    }
    same = len(last) <= 1 and None not in last
    return AllocationSummary(
        method=cfg.agent.allocator,
        rounds=max((r.rounds_total for r in monitor.agent_reports.values()), default=0),
        first_agreed_ms=percentiles(first),
        all_agreed_ms=percentiles([r["agreed_ms"] for rs in rounds.values() for r in rs]),  # as reported
        same_final_assignment=same,
        # the plan the mission started with: the earliest round of the whole team (a member left
        # out of a round under load would make a partial plan look cheap)
        first_assignment=min(
            (r for rs in rounds.values() for r in rs if len(r["members"]) == cfg.robots),
            key=lambda r: r["agreed_at"],
            default={},
        ).get("assignment"),
        final_assignment=final["assignment"] if final and same else None,
    )


def print_summary(summary: RunSummary) -> None:
    goals = (
        f"{summary.goals_reached}/{summary.goals_total} goals"
        if summary.goals_total is not None
        else f"explored {summary.goals_reached} frontier goals ({summary.goals_dropped} given up)"
    )
    print(
        f"\nmission {summary.mission} {ENDED.get(summary.ended, summary.ended)}: {goals}, "
        f"{summary.robots_home}/{summary.robots} home, {summary.collisions} collisions, "
        f"{summary.sim_time_s:.1f} s sim in {summary.wall_time_s:.1f} s wall"
    )
    if summary.coverage is not None:
        print(f"shared map: coverage {summary.coverage:.3f}, map IoU {summary.map_iou:.3f}")
    ates = [r.ate_m for r in summary.per_robot if r.ate_m is not None]
    finals = [r.final_error_m for r in summary.per_robot if r.final_error_m is not None]
    if ates:
        print(
            f"{summary.world_model} world, {summary.localization} localization: ATE {min(ates):.3f}-{max(ates):.3f} m, "
            f"final error at most {max(finals):.3f} m (against the world's truth)"
        )
    print(
        f"{'robot':>5} {'goals':>5} {'distance m':>10} {'collisions':>10} {'home':>5} {'SoC start':>9} "
        f"{'SoC end':>7} {'energy Wh':>9} {'stranded':>8}"
    )
    for r in summary.per_robot:
        soc_end = f"{r.soc_end:.3f}" if r.soc_end is not None else "-"
        print(
            f"{r.id:>5} {r.goals_reached:>5} {r.distance_m:>10.2f} {r.collisions:>10} "
            f"{'yes' if r.home else 'no':>5} {r.soc_start:>9.3f} {soc_end:>7} {r.energy_wh:>9.3f} "
            f"{'YES' if r.stranded else 'no':>8}"
        )
    print(f"energy drawn: {summary.energy_wh:.3f} Wh in all, {summary.stranded} robots stranded")
    radio = summary.world.get("radio", {})
    if radio.get("range_m"):
        dropped = sum(r.radio_dropped for r in summary.agent_reports.values())
        print(
            f"radio: {radio['range_m']:g} m, {'mesh' if radio.get('mesh') else 'one hop'}: its links joined all robots "
            "(hop by hop) "
            f"{100 * radio['connected_share']:.0f} % of the time; {dropped} messages from robots out of reach dropped"
        )
    failed = [f"{role} exited with code {code}" for role, code in summary.exit_codes.items() if code not in (0, None)]
    if failed:  # a process's crash ends only its own part: the rest fly on, and would hide it
        print(f"WARNING: {', '.join(failed)} (its own lines on stderr say why)")
    print_messages(summary.messages, summary.messages_logged, summary.channels, summary.mcap)
    if summary.logger.get("disk_full"):
        print(
            f"logger: its disk was full: {summary.logger['written']} messages written, "
            f"{summary.logger['dropped']} dropped for lack of room (the log is cut short)"
        )


def print_messages(m: MessagesSummary, logged: int, channels: int, mcap: str) -> None:
    """The messages of the run by kind, naming every loss; a warning where one sent reliably was lost
    (it reaches the log unless its process died, its link was cut or the logger's disk was full)."""
    published, lost = m.reliable.published + m.best_effort.published, m.reliable.lost + m.best_effort.lost
    print(f"messages: {published} published, {logged} logged in {channels} channels, {lost} lost -> {mcap}")

    def kind(name: str, c: MessageCount) -> str:
        who = ", ".join(f"{sender} {n}" for sender, n in c.lost_by_sender.items())
        return f"{name}: {c.published} published, {c.logged} logged, {c.lost} lost" + (f" ({who})" if who else "")

    print(f"  {kind('reliable', m.reliable)}")
    if m.best_effort_topics:
        print(
            f"  {kind('best-effort', m.best_effort)}: {', '.join(m.best_effort_topics)} are sent best-effort "
            "on the realtime clock: one that a busy link cannot take at once is dropped, by design"
        )
    else:
        print("  best-effort: none (on the lockstep clock every message is sent reliably)")
    if m.unnumbered:
        print(f"  {m.unnumbered} logged messages name no process that may send them (garbage): in neither count")
    if m.reliable.lost:
        who = ", ".join(f"{sender} {n}" for sender, n in m.reliable.lost_by_sender.items())
        print(
            f"WARNING: {m.reliable.lost} messages sent reliably were lost ({who}): the log lacks them "
            "(a process killed, a link cut, or the logger's disk full)"
        )
