"""The summary of a run, judged by the world's logged truth (`logs.truth`): per robot and for the
fleet, with what the agents said beside it; and its printed form."""

from __future__ import annotations

import json
from typing import Any

from base.stats import percentiles
from dream.config import FleetConfig
from dream.monitor import Monitor
from logs.stream import read_stream
from logs.truth import TruthReader


def summarize(
    cfg: FleetConfig, monitor: Monitor, wall: float, rss: dict[str, float], startup: list[float], logger: dict
) -> dict:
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
    per_robot = []
    for k in range(cfg.robots):
        task = monitor.tasks.get(k)
        w = by_id.get(k, {})
        last, arrived = monitor.battery.get(k), monitor.arrived.get(k)
        seen = truth.robot(k)
        home = bool(task and task.phase == "home") if cut else seen.home
        goals = sorted({*seen.goals, *later.get(k, ())})
        per_robot.append(
            {
                "id": k,
                "goals_reached": len(goals),
                "goals": goals,
                "distance_m": w.get("distance_m", task.distance_m if task else 0.0),
                "collisions": seen.collisions,
                "home": home,
                "dock": seen.dock,
                "soc_start": cfg.soc_per_robot[k] if cfg.soc_per_robot else 1.0,
                "soc_end": round(last.soc, 4) if last else None,
                "energy_wh": round(last.energy_wh, 4) if last else 0.0,
                "stranded": not home,
                "why_stranded": None if home else seen.why,
                "unconfirmed_goals": seen.unconfirmed,  # claimed, and the truth says otherwise
                # what the journey to home cost, and what waiting at home cost after it
                "journey": arrived
                and {
                    "time_s": arrived.stamp,
                    "distance_m": round(arrived.distance_m, 3),
                    "turn_rad": round(arrived.turn_rad, 3),
                    "energy_wh": round(arrived.energy_wh, 5),
                },
                "idle": arrived
                and last
                and {
                    "time_s": round(last.stamp - arrived.stamp, 3),
                    "energy_wh": round(last.energy_wh - arrived.energy_wh, 5),
                },
            }
        )
    reached_by = truth.reached_by
    for k, goals in later.items():
        for g in set(goals) - set(truth.robot(k).goals):
            reached_by.setdefault(g, []).append(k)
    return {
        "run": cfg.run,
        "robots": cfg.robots,
        "seed": cfg.world.seed,
        "clock": cfg.world.clock,
        "policy": cfg.agent.policy,
        "mission": cfg.world.mission,
        "goals_total": monitor.goals,  # none fixed when exploring
        "goals_reached": sum(r["goals_reached"] for r in per_robot),
        "goals_dropped": sum(len(g) for g in monitor.dropped.values()),
        **monitor.map_score(),
        "reached_by": {str(g): sorted(rs) for g, rs in sorted(reached_by.items())},
        "claimed_by": {str(g): rs for g, rs in sorted(monitor.reached_by.items())},  # what the agents said
        "robots_home": sum(r["home"] for r in per_robot),
        "collisions": sum(r["collisions"] for r in per_robot),
        "stranded": sum(r["stranded"] for r in per_robot),
        "energy_wh": round(sum(r["energy_wh"] for r in per_robot), 4),
        "sim_time_s": round(world.get("sim_time_s", monitor.sim_time), 3),
        "wall_time_s": round(wall, 3),
        "messages_published": sum(r.published for r in monitor.reports.values()),
        "messages_logged": logged,
        "mcap": str(cfg.out),
        "logger": logger,
        "truth": {
            **truth.coverage(),
            "log_cut": cut,
            "taken_from_claims": {
                "goals": {str(k): gs for k, gs in sorted(later.items()) if gs},
                "home": [r["id"] for r in per_robot if r["home"]] if cut else [],
            },
        },
        "channels": channels,
        "reports": sorted(monitor.reports),
        "world": {k: v for k, v in world.items() if k != "per_robot"},
        "allocation": allocation_summary(cfg, monitor),
        "agent_reports": {
            k: json.loads(r.extra) for k, r in sorted(monitor.reports.items()) if k.startswith("agent/") and r.extra
        },
        "processes": {
            "agent_rss_mb": percentiles([v for r, v in rss.items() if r.startswith("agent")]),
            "world_rss_mb": round(rss.get("world", 0.0), 1),
            "agent_startup_s": percentiles(startup),
        },
        "per_robot": per_robot,
    }


def allocation_summary(cfg: FleetConfig, monitor: Monitor) -> dict:
    """What the agents' rounds took, from their reports: how many, how long to agree, whether the
    agents ended with the same assignment."""
    rounds: dict[str, list[dict[str, Any]]] = {
        k: json.loads(r.extra).get("allocation", [])
        for k, r in monitor.reports.items()
        if k.startswith("agent/") and r.extra
    }
    first = [rs[0]["agreed_ms"] for rs in rounds.values() if rs]
    # The final round is the latest one agreed; the robots it left out (one that stopped for good,
    # say) keep an older plan, and rightly so: only its members must end with its assignment.
    final = max((rs[-1] for rs in rounds.values() if rs), key=lambda r: r["agreed_at"], default=None)
    last = {
        json.dumps(rounds[f"agent/{k}"][-1]["assignment"], sort_keys=True) if rounds.get(f"agent/{k}") else None
        for k in (final["members"] if final else [])
    }
    same = len(last) <= 1 and None not in last
    totals = [
        json.loads(r.extra).get("rounds_total", 0)
        for k, r in monitor.reports.items()
        if k.startswith("agent/") and r.extra
    ]
    return {
        "method": cfg.agent.allocator,
        "rounds": max(totals, default=0),
        "first_agreed_ms": percentiles(first),
        "all_agreed_ms": percentiles([r["agreed_ms"] for rs in rounds.values() for r in rs]),  # as reported
        "same_final_assignment": same,
        # the plan the mission started with: the earliest round of the whole team (a member left
        # out of a round under load would make a partial plan look cheap)
        "first_assignment": min(
            (r for rs in rounds.values() for r in rs if len(r["members"]) == cfg.robots),
            key=lambda r: r["agreed_at"],
            default={},
        ).get("assignment"),
        "final_assignment": final["assignment"] if final and same else None,
    }


def print_summary(summary: dict) -> None:
    goals = (
        f"{summary['goals_reached']}/{summary['goals_total']} goals"
        if summary["goals_total"] is not None
        else f"explored {summary['goals_reached']} frontier goals ({summary['goals_dropped']} given up)"
    )
    print(
        f"\nmission {summary['mission']}{' interrupted' if summary['interrupted'] else ''}: {goals}, "
        f"{summary['robots_home']}/{summary['robots']} home, {summary['collisions']} collisions, "
        f"{summary['sim_time_s']:.1f} s sim in {summary['wall_time_s']:.1f} s wall"
    )
    if summary["coverage"] is not None:
        print(f"shared map: coverage {summary['coverage']:.3f}, map IoU {summary['map_iou']:.3f}")
    print(
        f"{'robot':>5} {'goals':>5} {'distance m':>10} {'collisions':>10} {'home':>5} {'SoC start':>9} "
        f"{'SoC end':>7} {'energy Wh':>9} {'stranded':>8}"
    )
    for r in summary["per_robot"]:
        soc_end = f"{r['soc_end']:.3f}" if r["soc_end"] is not None else "-"
        print(
            f"{r['id']:>5} {r['goals_reached']:>5} {r['distance_m']:>10.2f} {r['collisions']:>10} "
            f"{'yes' if r['home'] else 'no':>5} {r['soc_start']:>9.3f} {soc_end:>7} {r['energy_wh']:>9.3f} "
            f"{'YES' if r['stranded'] else 'no':>8}"
        )
    print(f"energy drawn: {summary['energy_wh']:.3f} Wh in all, {summary['stranded']} robots stranded")
    print(
        f"messages: {summary['messages_published']} published, {summary['messages_logged']} logged "
        f"in {summary['channels']} channels -> {summary['mcap']}"
    )
    if summary["logger"].get("disk_full"):
        print(
            f"logger: its disk was full: {summary['logger']['written']} messages written, "
            f"{summary['logger']['dropped']} dropped for lack of room (the log is cut short)"
        )
