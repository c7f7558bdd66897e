"""The summary of a run, judged by the world's logged truth (`logs.truth`): per robot and for the
fleet, with what the agents said beside it; and its printed form."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

from agents.agent import AgentReport
from base.stats import percentiles
from dream.config import FleetConfig
from dream.monitor import Monitor
from logs.stream import read_stream
from logs.truth import TruthReader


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
    """What the fleet's processes cost: memory, and the agents' start-up."""

    agent_rss_mb: dict[str, float]
    world_rss_mb: float
    agent_startup_s: dict[str, float]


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

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def summarize(
    cfg: FleetConfig, monitor: Monitor, wall: float, rss: dict[str, float], startup: list[float], logger: dict
) -> RunSummary:
    """`logger`: what the logger last said it had written and dropped (`wait_logged`)."""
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
    log_info = read_stream(cfg.out, reader.on_message) if cfg.out.exists() else None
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
            agent_rss_mb=percentiles([v for r, v in rss.items() if r.startswith("agent")]),
            world_rss_mb=round(rss.get("world", 0.0), 1),
            agent_startup_s=percentiles(startup),
        ),
        per_robot=per_robot,
    )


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
        f"\nmission {summary.mission}{' interrupted' if summary.interrupted else ''}: {goals}, "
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
    print(
        f"messages: {summary.messages_published} published, {summary.messages_logged} logged "
        f"in {summary.channels} channels -> {summary.mcap}"
    )
    if summary.logger.get("disk_full"):
        print(
            f"logger: its disk was full: {summary.logger['written']} messages written, "
            f"{summary.logger['dropped']} dropped for lack of room (the log is cut short)"
        )
